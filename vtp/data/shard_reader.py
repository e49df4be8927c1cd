"""Read the samples of a shard straight from its bytes: the loader's hot path.

The shards are plain (uncompressed) tar archives in the webdataset layout, written by
``wds.TarWriter``. Reading them back through Python's ``tarfile``, as webdataset does, parses each
of a sample's member headers in pure Python, and ``np.load`` parses every ``.npy`` header again with
``ast.literal_eval``: more than the loader workers of a small machine can afford beside a training step.
Here a shard is mapped into memory, its 512-byte headers are walked with slicing only and checksummed all
at once with numpy, and each array is a view into the map behind a header parsed once per key.
``benchmarks/bench_loader.py`` measures both readers (docs/results/benchmarks).

Grouping follows webdataset: a member ``{key}.{suffix}`` belongs to sample ``key`` (``key`` ends
at the first dot of the file name), and consecutive members with the same key form one sample.
"""

from __future__ import annotations

import io
import mmap
from collections.abc import Iterator
from pathlib import Path

import numpy as np

BLOCK = 512
REGULAR = (ord("0"), 0, ord("7"))  # typeflags of regular files
PAX_HEADER = ord("x")
SKIPPED = (ord("5"), ord("g"))  # directories, global pax headers: nothing a sample holds


class ShardFormatError(ValueError):
    """The bytes are not a tar archive of samples (truncated, overwritten, or another format)."""


def _octal(field: memoryview) -> int:
    digits = bytes(field).strip(b"\0 ")
    try:
        return int(digits, 8) if digits else 0
    except ValueError:
        raise ShardFormatError(f"header field {bytes(field)!r} is not an octal number") from None


def _pax_path(record: memoryview) -> str | None:
    """The ``path`` of a pax extended header ("{length} {key}={value}\\n" records), if it sets one."""
    for line in bytes(record).decode("utf-8").splitlines():
        key, _, value = line.partition(" ")[2].partition("=")
        if key == "path":
            return value
    return None


def members(data: memoryview) -> list[tuple[str, int, int]]:
    """(name, offset, size) of every regular file in the archive, in order."""
    found, headers, pax_name = [], [], None
    offset, end = 0, len(data)
    while True:
        if offset + BLOCK > end:
            raise ShardFormatError(f"the archive ends at byte {end} without its end-of-archive marker (truncated?)")
        header = data[offset : offset + BLOCK]
        if header[0] == 0 and not any(header):  # end-of-archive marker
            break
        headers.append(offset)
        size, kind = _octal(header[124:136]), header[156]
        start = offset + BLOCK
        if start + size > end:
            raise ShardFormatError(f"member at byte {offset} runs past the end of the file (truncated?)")
        if kind == PAX_HEADER:
            pax_name = _pax_path(data[start : start + size])
        elif kind in REGULAR:
            name = pax_name or bytes(header[:100]).split(b"\0", 1)[0].decode("utf-8")
            if header[257:262] == b"ustar" and header[345] and not pax_name:
                name = bytes(header[345:500]).split(b"\0", 1)[0].decode("utf-8") + "/" + name
            found.append((name, start, size))
            pax_name = None
        elif kind not in SKIPPED:  # links, GNU long names, devices: not what wds.TarWriter writes
            raise ShardFormatError(f"member at byte {offset} has tar type {chr(kind)!r}, which this reader does not "
                                   "read")
        offset = start + -(-size // BLOCK) * BLOCK
    _check_sums(data, headers)
    return found


def _check_sums(data: memoryview, headers: list[int]) -> None:
    """Verify every header's checksum (the sum of its bytes, the checksum field read as spaces)."""
    if not headers:
        return
    rows = np.frombuffer(data, np.uint8)[np.asarray(headers)[:, None] + np.arange(BLOCK)]
    computed = rows.sum(1, dtype=np.int64) - rows[:, 148:156].sum(1, dtype=np.int64) + 8 * ord(" ")
    digits = rows[:, 148:154].astype(np.int64) - ord("0")  # tarfile writes "%06o\0"
    stored = digits @ (8 ** np.arange(5, -1, -1))
    unsure = np.flatnonzero((computed != stored) | (digits.min(1) < 0) | (digits.max(1) > 7))
    for i in unsure:  # another spelling of the number (other tar writers), or a real mismatch
        if _octal(data[headers[i] + 148 : headers[i] + 156]) != computed[i]:
            raise ShardFormatError(f"header checksum mismatch at byte {headers[i]} (overwritten?)")


def _open(path: str) -> memoryview:
    with open(path, "rb") as f:
        if f.seek(0, 2) == 0:
            raise ShardFormatError("the file is empty")
        # copy-on-write: writable views (torch needs them), pages read only when a member is used
        return memoryview(mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_COPY))


def _group(path: str, view: memoryview) -> list[dict]:
    samples: list[dict] = []
    for name, offset, size in members(view):
        base = name.rsplit("/", 1)[-1]
        stem, dot, suffix = base.partition(".")
        if not dot:
            raise ShardFormatError(f"{path}: member {name!r} has no suffix")
        key = name[: len(name) - len(base)] + stem
        if not samples or samples[-1]["__key__"] != key:
            samples.append({"__key__": key, "__url__": path})
        sample, suffix = samples[-1], suffix.lower()
        if suffix in sample:
            raise ShardFormatError(f"{path}: sample {key} holds {suffix} twice")
        sample[suffix] = view[offset : offset + size]
    return samples


def read_samples(path: str | Path, expected: int | None = None) -> Iterator[dict]:
    """The samples of one shard: ``{"__key__", "__url__", suffix: memoryview}`` each.

    The views share one copy-on-write memory map of the shard, kept open as long as a sample is.
    With ``expected``, a shard that holds another number of samples raises ShardFormatError before it
    yields any: a shard cut at a sample boundary is still a valid tar archive.
    """
    path = str(path)
    samples = _group(path, _open(path))
    if expected is not None and len(samples) != expected:
        raise ShardFormatError(f"it holds {len(samples)} samples where dataset.json says {expected} (truncated or "
                               "rewritten?)")
    yield from samples


def count_samples(path: str | Path) -> int:
    """How many samples a shard holds (its tar headers walked and checksummed; no data read)."""
    path = str(path)
    return len(_group(path, _open(path)))


class NpyDecoder:
    """``np.load`` for ``.npy`` bytes, pickle refused, each distinct header parsed once.

    The arrays are views into the given buffer (writable if it is).
    """

    def __init__(self):
        self._headers: dict[bytes, tuple[np.dtype, tuple[int, ...], bool]] = {}

    def __call__(self, buf: memoryview) -> np.ndarray:
        if bytes(buf[:6]) != b"\x93NUMPY" or len(buf) < 12:
            raise ValueError("not a .npy file")
        start = 10 + int.from_bytes(buf[8:10], "little") if buf[6] == 1 else 12 + int.from_bytes(buf[8:12], "little")
        head = bytes(buf[:start])
        spec = self._headers.get(head)
        if spec is None:
            spec = self._headers[head] = self._parse(head)
        dtype, shape, fortran = spec
        count = int(np.prod(shape))
        if len(buf) - start != count * dtype.itemsize:
            raise ValueError(f"{len(buf) - start} data bytes for an array of {shape} {dtype}")
        array = np.frombuffer(buf, dtype, count=count, offset=start)
        return array.reshape(shape[::-1]).T if fortran else array.reshape(shape)

    @staticmethod
    def _parse(head: bytes) -> tuple[np.dtype, tuple[int, ...], bool]:
        f = io.BytesIO(head)
        version = np.lib.format.read_magic(f)
        read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, fortran, dtype = read(f)
        if dtype.hasobject:
            raise ValueError("object arrays need pickle, which is refused")
        return dtype, shape, fortran
