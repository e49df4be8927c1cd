"""`vtp data --part K/N` and `--finalize`: shards written by workers, processes or machines, same bytes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import webdataset as wds

from vtp.cli import main
from vtp.data.config import load_data_config
from vtp.data.datamodule import ShardDataModule
from vtp.data.integrity import read_manifest
from vtp.data.shards import TarShardWriter, part_of, plan_shards
from vtp.data.writer import PARTS, IncompleteError, finalize, generate

from conftest import TINY


def shard_bytes(root: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(root.glob("*.tar"))}


@pytest.fixture(scope="module")
def crossing(crossing_data) -> tuple[Path, Path]:
    """A config whose shards (5 samples) cut episodes (6 steps), and the folder one run writes with it."""
    return crossing_data.parent / "data.yaml", crossing_data


def test_the_shard_writer_writes_webdatasets_bytes(tmp_path):
    rng = np.random.default_rng(0)
    samples = [{"__key__": f"ep{e:06d}t0000", "rgb.npy": rng.integers(0, 255, (64, 64, 3), dtype=np.uint8),
                "force.npy": rng.random(20, dtype=np.float32), "flow.npy": rng.random((4, 4, 2)).astype(np.float16),
                "meta.json": {"episode": e, "box_poses": [{"position": [0.1, 0.2, 0.3]}]}} for e in range(3)]
    for count in (0, 1, 3):  # the end-of-archive padding, whatever the length
        ours, theirs = tmp_path / f"ours{count}.tar", tmp_path / f"theirs{count}.tar"
        writer = TarShardWriter(ours)
        with wds.TarWriter(str(theirs), mtime=0) as reference:
            for sample in samples[:count]:
                writer.write(sample)
                reference.write(sample)
        writer.close()
        assert ours.read_bytes() == theirs.read_bytes()


def test_parts_cover_every_shard_once():
    shards = [s for split, n in (("train", 23), ("val", 4), ("test", 4)) for s in plan_shards(split, n * 10, 10, 4)]
    for n in (1, 2, 3, 7, 40):
        parts = [part_of(shards, (k, n)) for k in range(1, n + 1)]
        assert [s for part in parts for s in part] == shards
        assert max(map(len, parts)) - min(map(len, parts)) <= 1


# two `vtp data` processes; the parts in one process: test_a_part_alone_leaves_the_manifest_to_the_last
@pytest.mark.slow
def test_two_parts_in_two_processes_give_one_runs_bytes_and_manifest(crossing, tmp_path):
    config, single = crossing
    out = tmp_path / "shared"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    command = [sys.executable, "-m", "vtp.cli", "data", "--config", str(config), "--out", str(out), "--quiet"]
    runs = [subprocess.Popen(command + ["--part", f"{k}/2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, env=env) for k in (1, 2)]
    outputs = [run.communicate(timeout=120) for run in runs]
    assert [run.returncode for run in runs] == [0, 0], outputs
    assert shard_bytes(out) == shard_bytes(single)
    assert (out / "dataset.json").read_bytes() == (single / "dataset.json").read_bytes()  # the last part wrote it
    # any process writes it again from the shards, with the config they were made with
    (out / "dataset.json").unlink()
    assert main(["data", "--finalize", "--out", str(out), "--quiet"]) == 0
    assert (out / "dataset.json").read_bytes() == (single / "dataset.json").read_bytes()


def test_a_part_alone_leaves_the_manifest_to_the_last(crossing, tmp_path, capsys):
    config, single = crossing
    out = tmp_path / "shared"
    assert main(["data", "--config", str(config), "--out", str(out), "--quiet", "--part", "2/3"]) == 0
    assert "other parts' shards are still missing" in capsys.readouterr().out
    assert not (out / "dataset.json").exists()
    written = shard_bytes(out)
    assert written and all(single.joinpath(name).read_bytes() == data for name, data in written.items())
    assert main(["data", "--finalize", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"vtp data: {out}: ") and "missing: train-000000.tar" in err
    with pytest.raises(IncompleteError, match="missing"):
        finalize(out)
    assert generate(load_data_config(config), out, progress=False, part=(3, 3)) is None  # part 1 is missing
    assert generate(load_data_config(config), out, progress=False, part=(1, 3)) is not None  # the last one
    assert shard_bytes(out) == shard_bytes(single)
    assert (out / "dataset.json").read_bytes() == (single / "dataset.json").read_bytes()


def test_finalize_refuses_a_damaged_shard_of_another_part(crossing, tmp_path, capsys):
    config, single = crossing
    out = tmp_path / "shared"
    generate(load_data_config(config), out, progress=False, part=(1, 2))
    generate(load_data_config(config), out, progress=False, part=(2, 2))
    (out / "dataset.json").unlink()
    shard = sorted(out.glob("val-*.tar"))[0]
    data = bytearray(shard.read_bytes())
    data[600] ^= 0xFF
    shard.write_bytes(bytes(data))
    assert main(["data", "--finalize", "--out", str(out)]) == 1
    assert f"{shard.name}: sha256 differs" in capsys.readouterr().err
    assert shard.is_file() and not (out / "dataset.json").exists()  # reported, not deleted: it is not this run's


def test_part_and_finalize_usage_errors(tmp_path, capsys):
    assert main(["data", "--config", str(TINY), "--out", str(tmp_path), "--part", "1/2", "--overwrite"]) == 2
    assert "--overwrite with --part" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["data", "--part", "3/2"])
    assert main(["data", "--finalize", "--out", str(tmp_path / "nowhere")]) == 2
    assert "holds no `vtp data` output" in capsys.readouterr().err


def test_a_dataset_written_before_the_friction_keys_still_loads(tiny_data, tmp_path):
    """dataset.json files of earlier vtp versions have no friction_model / friction_stiffness: they still load."""
    root = tmp_path / "old"
    root.mkdir()
    for path in tiny_data.glob("*.tar"):
        (root / path.name).symlink_to(path)
    manifest = json.loads((tiny_data / "dataset.json").read_text())
    for key in ("friction_model", "friction_stiffness"):
        del manifest["config"]["sim"]["finger"][key]
    manifest["config"]["sim"]["finger"]["joint_friction"] = 0.005
    (root / "dataset.json").write_text(json.dumps(manifest))
    assert read_manifest(root)["samples"] == 72
    dm = ShardDataModule(str(root), batch_size=4, num_workers=0, keys=["proprio", "force", "action"])
    assert sum(len(b["action"]) for b in dm._loader("val")) == 12
    assert main(["data", "verify", str(root), "--quiet"]) == 0


def test_a_folder_of_the_old_step_is_not_resumed_with_the_new(tiny_data, tmp_path, capsys):
    """Shards made before the friction keys existed were made with the motors: resuming them with the new step
    would mix two physics in one dataset."""
    root = tmp_path / "old"
    root.mkdir()
    (root / PARTS).mkdir()
    held = json.loads((tiny_data / PARTS / "config.json").read_text())
    for key in ("friction_model", "friction_stiffness"):
        del held["sim"]["finger"][key]
    (root / PARTS / "config.json").write_text(json.dumps(held))
    assert main(["data", "--config", str(TINY), "--out", str(root), "--quiet"]) == 2
    assert "another config" in capsys.readouterr().err
