"""`vtp data --launcher ray`: the shards as Ray tasks on a local Ray of 2 CPUs, byte for byte the local run's;
a task whose worker process is killed is retried by Ray and writes its shard once.

Ray is the optional extra `vtp[ray]`: without it these tests are skipped, except in CI (CI set), where a
skipped Ray test would hide that the launcher is untested, so they fail.
"""

from __future__ import annotations

import os
import shutil
import signal
import sys
import threading
from pathlib import Path

import pytest

from vtp.cli import main
from vtp.data.config import load_data_config
from vtp.data.ray_launcher import TASK_NAME
from vtp.data.shards import PARTS
from vtp.data.writer import generate

from conftest import TINY

if os.environ.get("CI"):
    import ray  # CI installs the extra: a missing Ray fails there
else:
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install '.[ray]'); CI fails instead")


def folder_bytes(root: Path) -> dict[str, bytes]:
    """Every shard and dataset.json of a `vtp data` folder, and the names of any other file in it."""
    files = {p.name: p.read_bytes() for p in sorted(root.glob("*.tar"))}
    files["dataset.json"] = (root / "dataset.json").read_bytes()
    files["others"] = sorted(p.name for p in root.iterdir() if p.suffix not in (".tar", ".json")
                             and p.name not in (PARTS, ".vtp-lock")).__repr__().encode()
    return files


@pytest.fixture(scope="module")
def local_ray():
    """A Ray instance of this process with 2 CPUs, which `vtp data --launcher ray` then uses."""
    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def local_run(tmp_path_factory) -> Path:
    """The tiny data written by 2 local processes (`vtp data --workers 2`)."""
    out = tmp_path_factory.mktemp("local") / "data"
    assert generate(load_data_config(TINY, workers=2), out, progress=False) is not None
    return out


def ray_args(out: Path) -> list[str]:
    return ["data", "--config", str(TINY), "--out", str(out), "--workers", "2", "--quiet", "--launcher", "ray"]


def test_ray_tasks_write_the_local_runs_bytes(local_ray, local_run, tmp_path):
    out = tmp_path / "ray"
    assert main(ray_args(out)) == 0
    assert folder_bytes(out) == folder_bytes(local_run)  # every shard, and dataset.json, byte for byte


def _kill_first_task(killed: list[int], stop: threading.Event) -> None:
    """SIGKILL the first Ray worker process seen running a shard task (titled ray::vtp_data_shard)."""
    while not stop.is_set():
        for entry in Path("/proc").iterdir():
            try:
                if entry.name.isdigit() and (entry / "cmdline").read_bytes().startswith(f"ray::{TASK_NAME}".encode()):
                    os.kill(int(entry.name), signal.SIGKILL)
                    killed.append(int(entry.name))
                    return
            except OSError:  # gone meanwhile
                continue
        stop.wait(0.02)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="finds the task's process in /proc")
def test_a_task_killed_mid_shard_is_retried_and_writes_its_shard_once(local_ray, local_run, tmp_path):
    out, killed, stop = tmp_path / "ray", [], threading.Event()
    watcher = threading.Thread(target=_kill_first_task, args=(killed, stop), daemon=True)
    watcher.start()
    try:
        assert main(ray_args(out)) == 0
    finally:
        stop.set()
        watcher.join()
    assert killed, "no shard task was seen running"
    assert folder_bytes(out) == folder_bytes(local_run)  # no shard twice, no temporary file left
    assert not list(out.glob("*.tmp"))


def test_a_half_written_temporary_is_replaced_by_the_retried_shard(local_ray, local_run, tmp_path):
    """What a writer killed mid-shard leaves (its temporary file, half the tar; the shard not renamed yet): the
    next run writes that shard alone, whole, and removes the temporary file."""
    out = tmp_path / "ray"
    shutil.copytree(local_run, out)
    shard = out / "train-000001.tar"
    half = shard.read_bytes()[: shard.stat().st_size // 2]
    shard.unlink()
    (out / PARTS / f"{shard.name}.json").unlink()
    (out / "dataset.json").unlink()
    (out / f"{shard.name}.12345-deadbeef.tmp").write_bytes(half)
    assert main(ray_args(out)) == 0
    assert folder_bytes(out) == folder_bytes(local_run)
    assert not list(out.glob("*.tmp"))


def test_without_ray_the_launcher_says_so_in_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError, as where it is not installed
    assert main(ray_args(tmp_path / "out")) == 2
    err = capsys.readouterr().err.strip()
    assert err == "vtp data: --launcher ray needs Ray, which is not installed: pip install 'vtp[ray]'"
