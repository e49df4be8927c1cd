"""What `vtp data import` and `vtp data export` read and write, through the real CLI on files built here: an
HDF5 file whose data lies in other files (external storage, external links, virtual datasets) or whose soft
links lead nowhere, an npz episode with a pickled array, an npz export onto a full disk. Each is refused in
one line, exit 2, with every input and earlier output as it was, and no byte of a file outside the source in
any output."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from cli.test_faults import error_line, folder_sha, small_disk, vtp, vtp_limited  # noqa: F401 (small_disk: a fixture)
from test_import import BARE_MAPPING, h5py, write_npz_episodes  # noqa: F401 (h5py: a fixture)

MARKER = b"SEC?RET?"  # as float32 about 0.76 and 0.83: values an import takes for joint angles, were it to read them
JOINTS = 8  # columns of a demo's joints: one row, 32 bytes, holds the marker whole
STEPS = 5
HDF5_MAPPING = {"proprio": {"key": "joints", "units": "rad"}, "action": {"key": "actions", "units": "rad"},
                "split": "random", "min_shards": 1}


def outside_files(h5, folder: Path) -> Path:
    """A folder beside the source's: a raw file of the marker and an HDF5 file whose dataset ``x`` holds it."""
    folder.mkdir()
    secret = MARKER * (JOINTS * (STEPS + 1) // 2)
    (folder / "secret.bin").write_bytes(secret)
    with h5.File(folder / "other.h5", "w") as f:
        f["x"] = np.frombuffer(secret, np.float32).reshape(STEPS + 1, JOINTS)
    return folder


def robomimic_file(h5, path: Path) -> Path:
    """Four demos in robomimic's layout, of what HDF5_MAPPING imports."""
    rng = np.random.default_rng(0)
    path.parent.mkdir()
    with h5.File(path, "w") as f:
        for n in range(4):
            f[f"data/demo_{n}/obs/joints"] = rng.uniform(-1, 1, (STEPS + 1, JOINTS)).astype(np.float32)
            f[f"data/demo_{n}/actions"] = rng.uniform(-1, 1, (STEPS, 3)).astype(np.float32)
    return path


def external_storage(h5, obs, outside: Path) -> None:
    obs.create_dataset("joints", (STEPS + 1, JOINTS), np.float32,
                       external=[(str(outside / "secret.bin"), 0, 4 * JOINTS * (STEPS + 1))])


def virtual(source: str):
    def spoil(h5, obs, outside: Path) -> None:
        layout = h5.VirtualLayout((STEPS + 1, JOINTS), np.float32)
        layout[:] = h5.VirtualSource(str(outside / source), "x", (STEPS + 1, JOINTS))
        obs.create_virtual_dataset("joints", layout)
    return spoil


def external_link(target: str):
    def spoil(h5, obs, outside: Path) -> None:
        obs["joints"] = h5.ExternalLink(str(outside / target), "/x")
    return spoil


def soft_loop(h5, obs, outside: Path) -> None:
    obs["joints"] = h5.SoftLink("/data/demo_1/obs/loop")
    obs["loop"] = h5.SoftLink("/data/demo_1/obs/joints")


def soft_dangling(h5, obs, outside: Path) -> None:
    obs["joints"] = h5.SoftLink("/data/demo_1/obs/gone")


OUTSIDE = "; an import reads only what source.hdf5 holds itself: copy the data into it"
SOFT = "; point it at an object of the file, or delete it"


@pytest.mark.parametrize("spoil, says", [
    (external_storage, "keeps its values in {outside}/secret.bin (HDF5 external storage)" + OUTSIDE),
    (external_link("other.h5"), "is an external link to /x in {outside}/other.h5" + OUTSIDE),
    (external_link("missing.h5"), "is an external link to /x in {outside}/missing.h5" + OUTSIDE),
    (external_link("secret.bin"), "is an external link to /x in {outside}/secret.bin" + OUTSIDE),
    (virtual("other.h5"), "is a virtual dataset of x in {outside}/other.h5" + OUTSIDE),
    (virtual("missing.h5"), "is a virtual dataset of x in {outside}/missing.h5" + OUTSIDE),
    (soft_loop, "is a soft link to /data/demo_1/obs/loop, which leads back to itself (a loop of soft links)" + SOFT),
    (soft_dangling, "is a soft link to /data/demo_1/obs/gone, which the file does not hold" + SOFT),
], ids=["external-storage", "external-link", "external-link-missing", "external-link-not-hdf5", "virtual",
        "virtual-missing", "soft-loop", "soft-dangling"])
def test_an_hdf5_import_reads_nothing_outside_its_source(h5py, tmp_path, capsys, spoil, says):  # noqa: F811
    """The earlier import at --out (--overwrite) stays as it was; no byte of the outside files is anywhere."""
    outside = outside_files(h5py, tmp_path / "outside")
    source = robomimic_file(h5py, tmp_path / "in" / "source.hdf5")
    (tmp_path / "map.yaml").write_text(yaml.safe_dump(HDF5_MAPPING))
    argv = ["data", "import", "--format", "hdf5", source, "--mapping", tmp_path / "map.yaml", "--out",
            tmp_path / "out", "--overwrite", "--quiet"]
    assert vtp(argv, capsys)[0] == 0
    with h5py.File(source, "a") as f:
        del f["data/demo_1/obs/joints"]
        spoil(h5py, f["data/demo_1/obs"], outside)
    before = folder_sha(tmp_path)
    code, err = vtp(argv, capsys)
    assert code == 2, err
    assert error_line(err, "vtp data import:") == \
        f"vtp data import: {source}: data/demo_1/obs/joints " + says.format(outside=outside)
    assert folder_sha(tmp_path) == before
    leaked = [p for p in tmp_path.rglob("*") if p.is_file() and outside not in p.parents and MARKER in p.read_bytes()]
    assert not leaked


class Touches:
    """Unpickled, it creates the file ``path``: what a pickle in a data file can do."""

    def __init__(self, path: Path):
        self.path = path

    def __reduce__(self):
        return Path.touch, (self.path,)


@pytest.mark.parametrize("key, mapping", [("split", {"split": "file"}), ("skin", {})], ids=["split", "skin"])
def test_an_npz_object_array_is_refused_naming_file_and_array(tmp_path, capsys, key, mapping):
    """Where numpy would have to unpickle (and run what the pickle says) the line names the file, the array and
    the fix; the earlier import at --out (--overwrite) stays as it was."""
    episodes = tmp_path / "episodes"
    held = write_npz_episodes(episodes, np.random.default_rng(2))
    for e, arrays in held.items():
        np.savez(episodes / f"episode_{e:06d}.npz", **arrays, split=np.array("train" if e < 3 else "val"))
    (tmp_path / "map.yaml").write_text(yaml.safe_dump(BARE_MAPPING | mapping))
    argv = ["data", "import", "--format", "npz", episodes, "--mapping", tmp_path / "map.yaml", "--out",
            tmp_path / "out", "--overwrite", "--quiet"]
    assert vtp(argv, capsys)[0] == 0
    ran = tmp_path / "ran"
    spoiled = episodes / "episode_000002.npz"
    np.savez(spoiled, **held[2] | {"split": np.array("train"), key: np.array([Touches(ran)], dtype=object)})
    before = folder_sha(tmp_path)
    code, err = vtp(argv, capsys)
    assert code == 2, err
    assert error_line(err, "vtp data import:") == (
        f"vtp data import: {spoiled}: {key} is an object array, which is not loaded since unpickling it would run "
        "code from the file: save it as numbers or strings (np.asarray(value, dtype=str), not dtype=object)")
    assert folder_sha(tmp_path) == before and not ran.exists()


@pytest.mark.parametrize("disk", ["tmpfs", "fsize"])
def test_an_npz_export_onto_a_full_disk_names_the_file(disk, small_disk, tiny_data, tmp_path, capsys):  # noqa: F811
    """tmpfs: the line gives the free space; fsize: the earlier export at --out (--overwrite) stays as it was."""
    data = folder_sha(tiny_data)
    export = ["data", "export", tiny_data, "--format", "npz", "--quiet"]
    if disk == "tmpfs":
        where = small_disk(free=1_500_000)  # two or so of the six episodes fit (600 kB each)
        out = where / "npz"
        before = folder_sha(where)
        code, err = vtp([*export, "--out", out], capsys)
        reason = r"no space left on device \(\d+ free\)"
    else:
        where = tmp_path
        out = where / "npz"
        assert vtp([*export, "--out", out], capsys)[0] == 0
        before = folder_sha(where)
        done = vtp_limited(300_000, [*export, "--out", out, "--overwrite"])
        code, err = done.returncode, done.stderr
        reason = re.escape("file too large (the file-size limit, ulimit -f)")
    assert code == 2, err
    line = error_line(err, "vtp data export:")
    assert re.fullmatch(rf"vtp data export: cannot write {re.escape(str(out))}/episode_\d{{6}}\.npz: {reason}; "
                        "nothing was left under that name", line), line
    assert folder_sha(where) == before and not list(where.glob(".npz.*"))
    assert out.exists() == (disk == "fsize")
    assert folder_sha(tiny_data) == data
