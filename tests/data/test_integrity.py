"""Trust nothing on disk: damaged, truncated and poisoned shards, a damaged dataset.json, Ctrl-C on `vtp data`.

Real shards (copies of the tiny data), damaged byte by byte; the real CLI.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import webdataset as wds

from vtp.cli import main
from vtp.data.config import load_data_config
from vtp.data.datamodule import CorruptShardError, NonFiniteSampleError, ShardDataModule
from vtp.data.integrity import ManifestError, value_problem
from vtp.data.shard_reader import members, read_samples
from vtp.data.shards import plan_shards
from vtp.data.writer import PARTS, ShardSink, SimulationError

from conftest import CONF, TINY, fit_args


def copy_of(tiny_data: Path, dst: Path) -> Path:
    shutil.copytree(tiny_data, dst)
    return dst


def member(shard: Path, sample: int, suffix: str) -> tuple[int, int]:
    """(offset, size) of the data of member ``suffix`` of the ``sample``-th sample of ``shard``."""
    found = [(o, n) for name, o, n in members(memoryview(shard.read_bytes())) if name.endswith(f".{suffix}")]
    return found[sample]


def overwrite(shard: Path, offset: int, data: bytes) -> None:
    with open(shard, "r+b") as f:  # in place: the tar headers (and their checksums) stay valid
        f.seek(offset)
        f.write(data)


def read_split(root: Path, split: str) -> int:
    dm = ShardDataModule(str(root), batch_size=4, num_workers=0, keys=["proprio", "force", "action"])
    return sum(len(b["action"]) for b in dm._loader(split))


def shard_bytes(root: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(root.glob("*.tar"))}


def one_line(err: str, prefix: str) -> str:
    """The error lines of ``prefix`` (other lines: pybullet's build banner, Lightning's seed log): exactly one."""
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.startswith(prefix)]
    assert len(lines) == 1, err
    return lines[0]


def test_verify_passes_a_whole_dataset_and_names_a_shard_with_flipped_bytes(tiny_data, tmp_path, capsys):
    assert main(["data", "verify", str(tiny_data), "--quiet"]) == 0
    assert "all 8 shards" in capsys.readouterr().out
    root = copy_of(tiny_data, tmp_path / "d")
    shard = root / "val-000001.tar"
    offset, size = member(shard, 2, "rgb.npy")
    pixels = bytearray(shard.read_bytes()[offset + size - 100 : offset + size])
    overwrite(shard, offset + size - 100, bytes(b ^ 0xFF for b in pixels))
    assert main(["data", "verify", str(root), "--quiet"]) == 1
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("val-000001.tar: sha256 differs") and len(out) == 2
    assert out[1].startswith(f"vtp data verify: 1 of 8 shards of {root} are bad")
    # the rerun replaces it with the bytes it had
    assert main(["data", "--config", str(TINY), "--out", str(root), "--quiet"]) == 0
    assert "replacing val-000001.tar: sha256 differs" in capsys.readouterr().err
    assert shard_bytes(root) == shard_bytes(tiny_data)


def test_fit_test_and_validate_refuse_a_shard_whose_sha256_is_not_the_recorded_one(tiny_data, tmp_path, capsys):
    """One byte flipped inside an array leaves a readable shard with plausible values: only its hash tells."""
    root = copy_of(tiny_data, tmp_path / "d")
    for split in ("train", "val", "test"):
        shard = root / f"{split}-000001.tar"
        offset, size = member(shard, 1, "proprio.npy")
        overwrite(shard, offset + size - 2, bytes([shard.read_bytes()[offset + size - 2] ^ 0x01]))
    before = shard_bytes(root)
    run = tmp_path / "run"
    assert main(fit_args("proprio", root, run)) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("vtp fit: error: shard ") and "train-000001.tar: its sha256 differs" in err, err
    assert len(err.splitlines()) == 1 and "--data.init_args.verify false" in err
    assert not (run / "checkpoints").exists()  # refused before any training
    good = tmp_path / "good"
    assert main(fit_args("proprio", tiny_data, good, "--trainer.max_epochs", "1")) == 0
    capsys.readouterr()
    for verb, split in (("validate", "val"), ("test", "test")):
        assert main([verb, "--config", str(CONF / "proprio.yaml"), "--data.init_args.root", str(root),
                     "--trainer.logger.init_args.save_dir", str(tmp_path / verb),
                     "--ckpt_path", str(good / "checkpoints" / "last.ckpt")]) == 2
        err = capsys.readouterr().err.strip()
        assert f"{split}-000001.tar: its sha256 differs" in err and len(err.splitlines()) == 1, err
    # the user who must can skip the check
    assert main(fit_args("proprio", root, tmp_path / "skip", "--trainer.max_epochs", "1",
                         "--data.init_args.verify", "false")) == 0
    assert shard_bytes(root) == before  # nothing was rewritten


def test_verify_usage_and_missing_folder_exit_2(tmp_path, capsys):
    assert main(["data", "verify", str(tmp_path / "nowhere")]) == 2
    assert one_line(capsys.readouterr().err, "vtp data verify:").endswith("first")
    with pytest.raises(SystemExit) as stop:
        main(["data", "verify"])
    assert stop.value.code == 2


def test_truncated_shard_with_valid_end_of_archive_is_refused_and_replaced(tiny_data, tmp_path, capsys):
    root = copy_of(tiny_data, tmp_path / "d")
    shard = root / "val-000001.tar"
    samples = list(wds.tarfile_samples([{"url": str(shard)}]))
    assert len(samples) == 6
    with wds.TarWriter(str(shard), mtime=0) as w:  # a valid tar that ends three samples early
        for s in samples[:3]:
            w.write({k: v for k, v in s.items() if not k.startswith("__")} | {"__key__": s["__key__"]})
    assert len(list(read_samples(shard))) == 3  # nothing wrong with the archive as such
    with pytest.raises(CorruptShardError, match=r"val-000001\.tar .*holds 3 samples where dataset.json says 6"):
        read_split(root, "val")
    assert main(["data", "verify", str(root), "--quiet"]) == 1
    assert "val-000001.tar: holds 3 samples, 6 expected" in capsys.readouterr().out
    assert main(["data", "--config", str(TINY), "--out", str(root), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert one_line(err, "vtp data: replacing").startswith("vtp data: replacing val-000001.tar: holds 3 samples")
    assert shard_bytes(root) == shard_bytes(tiny_data)
    assert read_split(root, "val") == 12


@pytest.mark.parametrize("value", [np.nan, 1e37])
def test_poisoned_force_names_the_sample_and_the_shard(tiny_data, tmp_path, value):
    root = copy_of(tiny_data, tmp_path / "d")
    shard = root / "val-000000.tar"
    offset, size = member(shard, 1, "force.npy")
    overwrite(shard, offset + size - 4 * 20 + 4 * 7, np.float32(value).tobytes())  # link 7 of the second sample
    key = [s["__key__"] for s in read_samples(shard)][1]
    with pytest.raises(NonFiniteSampleError, match=rf"force\.npy of sample {key} in .*val-000000\.tar holds") as err:
        read_split(root, "val")
    assert ("non-finite" if np.isnan(value) else "1e+37") in str(err.value)
    assert isinstance(err.value, CorruptShardError) and isinstance(err.value, FloatingPointError)


def test_value_checks():
    assert value_problem(np.zeros(20, np.float32)) is None and value_problem(np.full(20, 9e5, np.float32)) is None
    assert "non-finite" in value_problem(np.array([0, np.inf], np.float32))
    assert "beyond" in value_problem(np.array([0, -2e6], np.float64))
    flow = np.zeros((64, 64, 2), np.float16)
    flow[3, 4, 1] = -65504
    assert value_problem(flow) is None
    flow[5, 6, 0] = np.nan
    assert "non-finite" in value_problem(flow)


def test_writer_refuses_a_blown_up_sample(tmp_path):
    cfg = load_data_config(TINY)
    sink = ShardSink(tmp_path, plan_shards("train", 4, cfg.shard_size, cfg.min_shards))
    (tmp_path / PARTS).mkdir()
    sample = {"__key__": "ep000003t0001", "force.npy": np.full(20, np.inf, np.float32),
              "meta.json": {"episode": 3, "step": 1}}
    with pytest.raises(SimulationError, match=r"episode 3 step 1: force\.npy holds a non-finite value"):
        sink.write(sample)


def test_dataset_without_hashes_is_refused_in_one_line_naming_its_version(tiny_data, tmp_path, capsys):
    """A dataset written before vtp recorded sha256s: refused by the readers and `vtp data verify`, naming its
    version and what to run."""
    root = copy_of(tiny_data, tmp_path / "d")
    manifest = json.loads((root / "dataset.json").read_text())
    for entry in manifest["splits"].values():
        del entry["shard_sha256"]
    (root / "dataset.json").write_text(json.dumps(manifest))
    with pytest.raises(ManifestError, match=r"a dataset of vtp \S+ \(schema 2\), written before vtp recorded its "
                       r"shards' sha256.*regenerate it with `vtp data`"):
        read_split(root, "val")
    assert main(["data", "verify", str(root), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "written before vtp recorded its shards' sha256" in err and "\n" not in err


def test_upgrade_records_an_older_dataset_s_layout_and_hashes_as_this_vtp_writes_them(tiny_data, tmp_path, capsys):
    root = copy_of(tiny_data, tmp_path / "d")
    manifest = json.loads((root / "dataset.json").read_text())
    del manifest["modalities"]
    for entry in manifest["splits"].values():
        del entry["shard_sha256"]
    (root / "dataset.json").write_text(json.dumps(manifest))
    assert main(["data", "verify", str(root), "--quiet"]) == 2
    assert f"`vtp data upgrade {root}` records them" in capsys.readouterr().err
    assert main(["data", "upgrade", str(root)]) == 0
    assert "recorded the layout (simulated soft finger, 20 links) and each shard's sha256" in capsys.readouterr().out
    assert (root / "dataset.json").read_bytes() == (tiny_data / "dataset.json").read_bytes()
    assert main(["data", "upgrade", str(root)]) == 0 and "nothing to do" in capsys.readouterr().out
    assert read_split(root, "val") == 12


@pytest.mark.parametrize("damage", ["not_json", "missing_key"])
def test_damaged_dataset_json_is_one_line_naming_it(tiny_data, tmp_path, capsys, damage):
    root = copy_of(tiny_data, tmp_path / "d")
    path = root / "dataset.json"
    if damage == "not_json":
        path.write_text(path.read_text()[:2000])
    else:
        manifest = json.loads(path.read_text())
        del manifest["splits"]["val"]["shard_sizes"]
        path.write_text(json.dumps(manifest))
    expected = "not JSON" if damage == "not_json" else "missing key 'splits.val.shard_sizes'"
    with pytest.raises(ManifestError, match=expected):
        ShardDataModule(str(root))
    assert main(["data", "verify", str(root), "--quiet"]) == 2
    line = one_line(capsys.readouterr().err, "vtp data verify:")
    assert str(path) in line and expected in line
    assert main(["data", "preview", "--data", str(root)]) == 2
    assert str(path) in one_line(capsys.readouterr().err, "vtp data preview:")
    assert main(fit_args("proprio", root, tmp_path / "run")) == 2
    line = one_line(capsys.readouterr().err, "vtp fit:")
    assert line.startswith(f"vtp fit: error: {path} is damaged") and expected in line


@pytest.mark.parametrize("option, message", [("batch_size", "batch_size must be an integer >= 1, got 0"),
                                             ("num_workers", "num_workers must be an integer >= 0, got -1")])
def test_impossible_loader_settings_are_one_line(tiny_data, tmp_path, capsys, option, message):
    value = "0" if option == "batch_size" else "-1"
    assert main(fit_args("proprio", tiny_data, tmp_path, f"--data.init_args.{option}", value)) == 2
    assert message in one_line(capsys.readouterr().err, "vtp fit:")
    with pytest.raises(ValueError, match=message):
        ShardDataModule(str(tiny_data), **{option: int(value)})


@pytest.mark.slow
def test_ctrl_c_keeps_finished_shards_and_the_rerun_completes_them(tiny_data, tmp_path):
    out = tmp_path / "d"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "vtp.cli", "data", "--config", str(TINY), "--out", str(out), "--workers", "2",
           "--quiet"]
    # a session of its own: the Ctrl-C goes to the whole process group, the workers included, as a terminal's does
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True)
    deadline = time.monotonic() + 120
    while not list(out.glob("*.tar")) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert proc.poll() is None, "vtp data finished before the first shard was seen"
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    line = one_line(err, "vtp data")
    kept = sorted(p.name for p in out.glob("*.tar"))
    assert kept and line == (f"vtp data: interrupted; {len(kept)} finished shards kept in {out}, "
                             "rerun the same command to resume")
    assert [line] == [x for x in err.splitlines() if not x.startswith("pybullet build time")]
    assert not list(out.glob("*.tmp")) and not (out / "dataset.json").exists()
    originals = {name: (out / name).stat().st_mtime_ns for name in kept}
    assert main(["data", "--config", str(TINY), "--out", str(out), "--quiet"]) == 0  # one worker: the same bytes
    assert {name: (out / name).stat().st_mtime_ns for name in kept} == originals
    assert shard_bytes(out) == shard_bytes(tiny_data)
    manifests = [json.loads((root / "dataset.json").read_text()) for root in (out, tiny_data)]
    assert manifests[0] == manifests[1]
