"""The fast shard reader agrees with webdataset's tarfile reader and np.load, and rejects what they reject."""

from __future__ import annotations

import io
import tarfile

import numpy as np
import pytest
import webdataset as wds

from vtp.data.shard_reader import NpyDecoder, ShardFormatError, count_samples, read_samples


def npy(array: np.ndarray, **kwargs) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, **kwargs)
    return buf.getvalue()


def test_same_samples_and_bytes_as_webdataset(tiny_data):
    for shard in sorted(tiny_data.glob("*.tar")):
        ours, theirs = list(read_samples(shard)), list(wds.tarfile_samples([{"url": str(shard)}]))
        assert [s["__key__"] for s in ours] == [s["__key__"] for s in theirs]
        for a, b in zip(ours, theirs):
            assert set(a) == set(b)
            assert all(bytes(a[k]) == b[k] for k in a if not k.startswith("__"))


def test_long_names_folders_and_odd_sizes(tmp_path):
    """Pax headers (names over 100 bytes), keys in folders, and members that do not fill a block."""
    shard = tmp_path / "s.tar"
    long_key = "run/" + "x" * 150 + "000"
    with wds.TarWriter(str(shard)) as w:
        w.write({"__key__": long_key, "a.npy": npy(np.arange(7, dtype=np.int16)), "txt": b"hello"})
        w.write({"__key__": "run/short", "a.npy": npy(np.ones((2, 3), np.float32, order="F")), "txt": b""})
    samples = list(read_samples(shard))
    assert [s["__key__"] for s in samples] == [long_key, "run/short"]
    decode = NpyDecoder()
    assert decode(samples[0]["a.npy"]).tolist() == list(range(7))
    assert bytes(samples[0]["txt"]) == b"hello" and bytes(samples[1]["txt"]) == b""
    assert (decode(samples[1]["a.npy"]) == np.ones((2, 3))).all()


def test_links_and_gnu_long_names_are_refused_not_misread(tmp_path):
    for fmt, member in ((tarfile.PAX_FORMAT, tarfile.TarInfo("a.link")),
                        (tarfile.GNU_FORMAT, tarfile.TarInfo("k" * 120 + ".npy"))):
        path = tmp_path / "odd.tar"
        with tarfile.open(path, "w", format=fmt) as tar:
            if member.name == "a.link":
                member.type, member.linkname = tarfile.SYMTYPE, "elsewhere"
                tar.addfile(member)
            else:
                member.size = 3
                tar.addfile(member, io.BytesIO(b"abc"))
        with pytest.raises(ShardFormatError, match="tar type"):
            list(read_samples(path))


def test_checksums_spelled_otherwise_are_accepted(tmp_path):
    """GNU tar and others may write the checksum with 7 digits or leading spaces: the same number."""
    path = tmp_path / "s.tar"
    with wds.TarWriter(str(path)) as w:
        w.write({"__key__": "a", "txt": b"x"})
    data = bytearray(path.read_bytes())
    value = int(bytes(data[148:154]), 8)
    data[148:156] = b"%7o\0" % value  # leading spaces
    path.write_bytes(bytes(data))
    assert [bytes(s["txt"]) for s in read_samples(path)] == [b"x"]


def test_decoder_matches_np_load_and_caches_headers():
    decode = NpyDecoder()
    for array in [np.arange(12, dtype=np.float16).reshape(3, 4), np.zeros((64, 64, 3), np.uint8),
                  np.asfortranarray(np.random.default_rng(0).normal(size=(5, 2))), np.float32(3.5)]:
        for _ in range(2):
            out = decode(memoryview(bytearray(npy(array))))
            assert out.dtype == array.dtype and out.shape == array.shape and (out == array).all()
    assert len(decode._headers) == 4
    assert decode(memoryview(bytearray(npy(np.ones(3))))).flags.writeable


@pytest.mark.parametrize("bad, message", [
    (npy(np.array([{"evil": 1}], dtype=object), allow_pickle=True), "pickle"),
    (npy(np.ones(4))[:-3], "data bytes"),
    (b"PK\x03\x04 not numpy", "not a .npy"),
])
def test_decoder_refuses_pickle_and_short_arrays(bad, message):
    with pytest.raises(ValueError, match=message):
        NpyDecoder()(memoryview(bad))


def test_truncated_overwritten_and_empty_shards_are_refused(tiny_data, tmp_path):
    data = (tiny_data / "val-000000.tar").read_bytes()
    second_header = 1024  # after the first member (action.npy, 140 bytes, one block)
    assert tarfile.open(tiny_data / "val-000000.tar").getmembers()[1].offset == second_header
    cases = {
        "truncated": (data[: len(data) // 2 + 100], "truncated"),
        "cut_between_members": (data[:second_header], "end-of-archive marker"),
        "renamed": (data[:second_header] + b"Z" * 20 + data[second_header + 20 :], "checksum"),
        "empty": (b"", "empty"),
        "not_tar": (b"\x89PNG" * 300, "octal|checksum"),
    }
    for name, (content, message) in cases.items():
        path = tmp_path / f"{name}.tar"
        path.write_bytes(content)
        with pytest.raises(ShardFormatError, match=message):
            list(read_samples(path))
    # tarfile, in webdataset's stream mode, takes a broken header for the end of the archive:
    # it would train on the first sample of this shard and drop the other five without a word
    assert len(list(wds.tarfile_samples([{"url": str(tmp_path / "renamed.tar")}]))) == 1


def test_sample_count_is_checked_before_any_sample_is_yielded(tiny_data):
    shard = tiny_data / "val-000000.tar"
    assert count_samples(shard) == len(list(read_samples(shard, expected=6))) == 6
    samples = read_samples(shard, expected=7)
    with pytest.raises(ShardFormatError, match="holds 6 samples where dataset.json says 7"):
        next(samples)
