"""`vtp data`: determinism, resumption, manifest, bad configs; and the data module that reads it."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from vtp.cli import main
from vtp.core.config import ConfigError
from vtp.core.modalities import keys_for
from vtp.core.schema import SCHEMA_VERSION
from vtp.data.config import load_data_config
from vtp.data.datamodule import CorruptShardError, ShardDataModule
from vtp.data.writer import PARTS, generate

from conftest import CONF


def tiny_config(**overrides):
    return load_data_config(CONF / "data_tiny.yaml", **overrides)


def shard_bytes(root: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(root.glob("*.tar"))}


def test_same_seed_same_bytes_with_one_and_two_workers(tiny_data, tmp_path):
    generate(tiny_config(workers=2), tmp_path, progress=False)
    assert shard_bytes(tmp_path) == shard_bytes(tiny_data)
    stats = json.loads((tiny_data / "dataset.json").read_text())["stats"]
    assert json.loads((tmp_path / "dataset.json").read_text())["stats"] == stats


def test_another_seed_gives_other_data(tiny_data, tmp_path):
    generate(tiny_config(seed=1, episodes=3, steps=2, min_shards=1), tmp_path, progress=False)
    ours, theirs = shard_bytes(tmp_path), shard_bytes(tiny_data)
    assert ours.keys() != theirs.keys() or ours != theirs


def test_interrupted_run_resumes_and_keeps_finished_shards(tiny_data, tmp_path):
    for path in tiny_data.glob("*.tar"):
        shutil.copy(path, tmp_path / path.name)
    shutil.copytree(tiny_data / PARTS, tmp_path / PARTS)
    # the run "stopped" while writing train-000002 and before train-000003 and the manifest
    (tmp_path / "train-000002.tar").rename(tmp_path / "train-000002.tar.tmp")
    (tmp_path / "train-000003.tar").unlink()
    (tmp_path / PARTS / "train-000003.tar.json").unlink()
    kept = {p.name: p.stat().st_mtime_ns for p in tmp_path.glob("*.tar")}
    generate(tiny_config(), tmp_path, progress=False)
    assert shard_bytes(tmp_path) == shard_bytes(tiny_data)
    assert {p.name: p.stat().st_mtime_ns for p in tmp_path.glob("*.tar") if p.name in kept} == kept
    assert not list(tmp_path.glob("*.tmp"))
    assert (tmp_path / "dataset.json").is_file()


def test_resuming_with_another_config_is_refused(tiny_data, tmp_path):
    shutil.copytree(tiny_data, tmp_path / "d")
    with pytest.raises(ConfigError, match="another config"):
        generate(tiny_config(steps=5), tmp_path / "d", progress=False)


def test_completing_a_folder_of_another_simulator_revision_is_refused(tiny_data, tmp_path):
    """Shards of another simulator revision are not completed with this one's, and a folder whose shards record
    no revision (an older vtp's) is refused, finished or not."""
    from vtp.data.writer import SIMULATOR_MARKER
    from vtp.sim.episode import SIMULATOR_REVISION

    old = tmp_path / "old"
    shutil.copytree(tiny_data, old)
    (old / PARTS / SIMULATOR_MARKER).write_text(json.dumps({"revision": SIMULATOR_REVISION - 1}))
    (old / "train-000001.tar").unlink()
    with pytest.raises(ConfigError, match=f"simulator revision {SIMULATOR_REVISION - 1}, and this vtp simulates "
                                          f"revision {SIMULATOR_REVISION}"):
        generate(tiny_config(), old, progress=False)
    (old / PARTS / SIMULATOR_MARKER).unlink()
    with pytest.raises(ConfigError, match=f"holds shards without {SIMULATOR_MARKER}, the simulator revision they "
                                          "were made with: a vtp older than this one wrote them"):
        generate(tiny_config(), old, progress=False)
    assert json.loads((tiny_data / "dataset.json").read_text())["simulator_revision"] == SIMULATOR_REVISION


def test_manifest_tells_counts_splits_stats_and_camera(tiny_data):
    m = json.loads((tiny_data / "dataset.json").read_text())
    splits = m["splits"]
    assert {s: splits[s]["samples"] for s in splits} == {"train": 48, "val": 12, "test": 12}
    episodes = [set(splits[s]["episodes"]) for s in splits]
    assert not (episodes[0] & episodes[1] or episodes[0] & episodes[2] or episodes[1] & episodes[2])
    for s in splits.values():
        assert len(s["shards"]) >= 2 and max(s["shard_sizes"]) - min(s["shard_sizes"]) <= 1
    assert 0 < m["contact_share"] < 1
    assert set(m["stats"]) == {"proprio", "force", "action", "vision", "flow"}
    assert len(m["stats"]["proprio"]["mean"]) == 23 and len(m["stats"]["force"]["std"]) == 20
    assert np.array(m["camera"]["view"]).shape == (4, 4) and np.array(m["camera"]["projection"]).shape == (4, 4)
    assert m["config"]["sim"]["physics_hz"] == 1000 and m["config"]["sim"]["log_hz"] == 10
    assert m["seed"] == 0 and m["schema_version"] == SCHEMA_VERSION
    for s in splits.values():  # each shard's sha256, as recorded in .parts when it was written
        parts = [json.loads((tiny_data / PARTS / f"{name}.json").read_text()) for name in s["shards"]]
        assert s["shard_sha256"] == [p["sha256"] for p in parts] and [p["count"] for p in parts] == s["shard_sizes"]
        assert s["shard_sha256"][0] == hashlib.sha256((tiny_data / s["shards"][0]).read_bytes()).hexdigest()


@pytest.mark.parametrize(
    "yaml_text, key",
    [
        ("sim:\n  finger:\n    stifness: 1.0\n", "sim.finger.stifness"),
        ("episods: 3\n", "episods"),
        ("sim:\n  finger:\n    stiffness: -1.0\n", "sim.finger.stiffness"),
        ("sim:\n  arm:\n    q2_range: [0.5, 0.2]\n", "sim.arm.q2_range"),
        ("split_fractions: {train: 0.9, val: 0.2, test: 0.1}\n", "split_fractions"),
        ("steps: 1\n", "steps"),  # ranges declared beside the fields (vtp.core.config.ranged)
        ("workers: 0\n", "workers"),
        ("shard_size: 0\n", "shard_size"),
        ("seed: -1\n", "seed"),
        ("sim:\n  finger:\n    damping: lots\n", "sim.finger.damping"),  # not a number
        ("sim:\n  finger:\n    link_mass: -1e-3\n", "sim.finger.link_mass"),  # a number (YAML 1.1 string), < 0
        ("sim:\n  gravity: .nan\n", "sim.gravity"),
    ],
)
def test_bad_config_fails_before_simulating_and_names_the_key(tmp_path, capsys, yaml_text, key):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml_text)
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_data_config(path)
    out = tmp_path / "out"
    assert main(["data", "--config", str(path), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and f"'{key}'" in err and str(path) in err and "Traceback" not in err
    assert not out.exists()


def test_bad_command_line_value_names_the_option(tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:  # refused as it is parsed (vtp.cli.args)
        main(["data", "--config", str(CONF / "data_tiny.yaml"), "--out", str(tmp_path / "o"), "--workers", "0"])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("vtp data: error: argument --workers: must be at least 1, got 0")
    assert len(err.splitlines()) == 1


def test_broken_yaml_is_one_line_naming_the_file(tmp_path, capsys):
    path = tmp_path / "broken.yaml"
    path.write_text("episodes: [3\nsteps: 4\n")
    assert main(["data", "--config", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and str(path) in err and "not valid YAML" in err


def test_yaml_1_1_exponent_floats_are_numbers(tmp_path):
    """YAML 1.1 reads `1e-3` (no dot) as a string: it is taken for the float it spells, and simulates."""
    path = tmp_path / "exp.yaml"
    path.write_text((CONF / "data_tiny.yaml").read_text() + "  finger:\n    damping: 1e-3\n    stiffness: 5e-1\n")
    cfg = load_data_config(path)
    assert cfg.sim.finger.damping == 0.001 and type(cfg.sim.finger.damping) is float and cfg.sim.finger.stiffness == 0.5
    out = tmp_path / "d"
    assert main(["data", "--config", str(path), "--out", str(out), "--episodes", "3", "--steps", "2", "--quiet"]) == 0
    assert json.loads((out / "dataset.json").read_text())["config"]["sim"]["finger"]["damping"] == 0.001


def test_typo_gets_a_suggestion(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("sim:\n  finger:\n    stifness: 1.0\n")
    with pytest.raises(ConfigError, match="did you mean 'stiffness'"):
        load_data_config(path)


def test_cli_writes_a_dataset_and_a_preview(tmp_path):
    out = tmp_path / "d"
    assert main(["data", "--config", str(CONF / "data_tiny.yaml"), "--out", str(out), "--episodes", "3",
                 "--steps", "4", "--quiet"]) == 0
    assert json.loads((out / "dataset.json").read_text())["samples"] == 12
    assert main(["data", "preview", "--data", str(out), "--split", "train"]) == 0
    assert (out / "preview.png").stat().st_size > 10_000


# --- the data module --------------------------------------------------------------------------------


def episodes_read(dm: ShardDataModule, split: str) -> list[tuple[int, int]]:
    keys = []
    for batch in dm._loader(split):
        keys += list(zip(batch["episode"].tolist(), batch["step"].tolist()))
    return keys


@pytest.mark.parametrize("workers", [0, 2])
def test_each_split_reads_its_own_shards(tiny_data, workers):
    dm = ShardDataModule(str(tiny_data), batch_size=4, num_workers=workers, keys=["proprio", "action"])
    manifest = json.loads((tiny_data / "dataset.json").read_text())
    for split in ("train", "val", "test"):
        keys = episodes_read(dm, split)
        assert {e for e, _ in keys} == set(manifest["splits"][split]["episodes"]), split
        assert len(keys) == len(set(keys)) == manifest["splits"][split]["samples"], split


def test_train_order_changes_every_epoch_eval_order_is_fixed(tiny_data):
    dm = ShardDataModule(str(tiny_data), batch_size=4, num_workers=0, keys=["action"], shuffle_buffer=8)
    loader = dm._loader("train")
    epoch = iter(range(10))
    loader.epoch_fn = lambda: next(epoch)
    first, second = ([tuple(b["step"].tolist()) + tuple(b["episode"].tolist()) for b in loader] for _ in range(2))
    assert first != second and sorted(first) != first
    assert episodes_read(dm, "val") == episodes_read(dm, "val") == sorted(episodes_read(dm, "val"))


def test_batches_are_standardised_and_only_needed_keys_are_decoded(tiny_data):
    dm = ShardDataModule(str(tiny_data), batch_size=48, num_workers=0, keys=keys_for(["proprio"], ["force"]))
    batch = dm.on_after_batch_transfer(next(iter(dm._loader("train"))), 0)
    assert set(batch) == {"proprio", "action", "next_force", "force", "episode", "step"}
    assert torch.allclose(batch["proprio"].mean(0)[20:], torch.zeros(3), atol=1e-3)  # train stats, whole train split
    assert batch["proprio"].dtype == torch.float32 and batch["proprio"].shape == (48, 23)
    images = ShardDataModule(str(tiny_data), batch_size=2, num_workers=0, keys=["vision", "flow"])
    raw = next(iter(images._loader("val")))  # what loader workers pass on: stored dtypes, channels last
    assert raw["vision"].dtype == torch.uint8 and raw["flow"].dtype == torch.float16
    assert raw["vision"].shape == (2, 64, 64, 3) and raw["flow"].shape == (2, 64, 64, 2)
    vision = images.on_after_batch_transfer(raw, 0)
    assert vision["vision"].shape == (2, 3, 64, 64) and vision["flow"].shape == (2, 2, 64, 64)
    assert vision["vision"].dtype == vision["flow"].dtype == torch.float32
    ordered = next(iter(images.split_loader("val", batch_size=2)))  # the analysis tools' loader: standardised
    assert all(torch.equal(ordered[k], vision[k]) for k in ("vision", "flow"))


def test_missing_folder_and_corrupt_shard_fail_clearly(tiny_data, tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        ShardDataModule(str(tmp_path / "nowhere"))
    shutil.copytree(tiny_data, tmp_path / "d")
    shard = tmp_path / "d" / "val-000001.tar"
    shard.write_bytes(shard.read_bytes()[: shard.stat().st_size // 2 + 100])
    dm = ShardDataModule(str(tmp_path / "d"), batch_size=4, num_workers=0, keys=["proprio", "action"])
    with pytest.raises(CorruptShardError, match="val-000001.tar"):
        episodes_read(dm, "val")
    (tmp_path / "d" / "test-000000.tar").unlink()
    with pytest.raises(FileNotFoundError, match="test-000000.tar"):
        ShardDataModule(str(tmp_path / "d"))


def test_pickled_npy_is_refused(tiny_data, tmp_path):
    import io

    import webdataset as wds

    shutil.copytree(tiny_data, tmp_path / "d")
    shard = tmp_path / "d" / "val-000000.tar"
    samples = list(wds.tarfile_samples([{"url": str(shard)}]))
    with wds.TarWriter(str(shard)) as w:
        for s in samples:
            buf = io.BytesIO()
            np.save(buf, np.array([{"evil": 1}] * 23, dtype=object), allow_pickle=True)
            s = ({k: v for k, v in s.items() if not k.startswith("__")}
                 | {"__key__": s["__key__"], "proprio.npy": buf.getvalue()})
            w.write(s)
    dm = ShardDataModule(str(tmp_path / "d"), batch_size=4, num_workers=0, keys=["proprio", "action"])
    with pytest.raises(CorruptShardError, match="proprio.npy"):
        episodes_read(dm, "val")
