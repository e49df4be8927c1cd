"""`vtp control --record` and `vtp data merge`: the episodes a controller played, as training data (PlaNet's
loop). Real closed-loop episodes on the tiny data's scene, real shards, the real CLI: the recording holds the
transitions executed, the merged folder is a dataset every reader takes, and a model fitted on it is refused
the recording's seed for control."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from vtp.cli import main
from vtp.control.config import load_control_config
from vtp.control.loop import run_task
from vtp.control.record import Recorder
from vtp.core.schema import parse_sample_key
from vtp.data.datamodule import ShardDataModule
from vtp.data.integrity import RECORDING, verify
from vtp.data.shard_reader import read_samples
from vtp.data.stats import SampleStats
from vtp.sim.layout import FINGER

from conftest import CONTROL_STEPS as STEPS
from conftest import fit_args, task_yaml


@pytest.fixture(scope="module")
def recorded(velocity_checkpoint, tmp_path_factory):
    """Touch and avoid, the learned (a tiny proprio model) and the reactive controller, recorded."""
    folder = tmp_path_factory.mktemp("record")
    from vtp import Predictor

    predictor = Predictor.from_checkpoint(velocity_checkpoint)
    recorder = Recorder(folder / "rec", ckpt_path="tiny", tasks=["touch", "avoid"], controllers=["learned", "reactive"])
    runs = []
    for task in ("touch", "avoid"):
        cfg = load_control_config(str(task_yaml(folder, task)), controllers=["learned", "reactive"], seed=2)
        result = run_task(cfg, predictor, progress=False, diagnose=False, recorder=recorder)
        runs += [run for name in cfg.controllers for run in result["runs"][name]]
    return folder / "rec", recorder.close(), runs


def _decoded(raw: dict) -> dict:
    out = {"__key__": raw["__key__"]}
    for name, value in raw.items():
        if name.endswith(".npy"):
            out[name] = np.load(io.BytesIO(bytes(value)))
        elif name.endswith(".json"):
            out[name] = json.loads(bytes(value))
    return out


def _samples(root: Path, shards: list[str]) -> list[dict]:
    return [_decoded(s) for shard in shards for s in read_samples(root / shard)]


def test_the_recording_holds_the_transitions_executed(recorded):
    root, recording, runs = recorded
    assert recording["seed"] == 2 and [e["controller"] for e in recording["episodes"]] == ["learned", "reactive"] * 2
    assert [e["steps"] for e in recording["episodes"]] == [r.record["steps"] for r in runs]
    assert recording["samples"] == sum(r.record["steps"] for r in runs) and 0 < recording["samples"] <= 4 * STEPS
    assert json.loads((root / RECORDING).read_text()) == recording
    samples = _samples(root, [s["name"] for s in recording["shards"]])
    assert len(samples) == recording["samples"]
    i = 0
    for index, run in enumerate(runs):
        for t, action in enumerate(run.actions):
            s = samples[i]
            assert parse_sample_key(s["__key__"]) == (index, t)
            assert {f"{k}" for k in s if not k.startswith("_")} >= set(FINGER.sample_keys()) | {"meta.json"}
            for key, (dtype, shape) in FINGER.sample_keys().items():
                assert s[key].dtype == dtype and s[key].shape == shape, key
            before, after = run.readings[t], run.readings[t + 1]
            np.testing.assert_array_equal(s["proprio.npy"], before.proprio)
            np.testing.assert_array_equal(s["next_proprio.npy"], after.proprio)
            np.testing.assert_array_equal(s["force.npy"], before.force)
            np.testing.assert_array_equal(s["next_object_force.npy"], after.object_force)
            np.testing.assert_array_equal(s["action.npy"], action.astype(np.float32))
            assert np.isfinite(s["flow.npy"]).all() and s["rgb.npy"].any()
            assert s["meta.json"]["recorded"]["controller"] == ("learned", "reactive")[index % 2]
            i += 1


def test_merge_adds_the_recording_to_the_training_split(tiny_data, recorded, tmp_path, capsys):
    root, recording, _ = recorded
    out = tmp_path / "merged"
    assert main(["data", "merge", str(tiny_data), str(root), "--out", str(out)]) == 0
    assert f"{recording['samples']} recorded training samples" in capsys.readouterr().out
    base = json.loads((tiny_data / "dataset.json").read_text())
    merged = json.loads((out / "dataset.json").read_text())
    for split in ("val", "test"):
        assert merged["splits"][split] == base["splits"][split]
    train, base_train = merged["splits"]["train"], base["splits"]["train"]
    assert train["samples"] == base_train["samples"] + recording["samples"]
    assert train["shards"][: len(base_train["shards"])] == base_train["shards"]
    assert merged["seeds"] == [0, 2] and [s["kind"] for s in merged["sources"]] == ["vtp data", "vtp control --record"]
    assert verify(out, progress=False)[1] == []

    samples = _samples(out, train["shards"])
    keys = [s["__key__"] for s in samples]
    assert len(set(keys)) == len(keys)  # the recorded episodes numbered after the base's
    assert sorted({parse_sample_key(k)[0] for k in keys}) == sorted(train["episodes"])
    stats = SampleStats()
    for s in samples:
        stats.add(s)
    expected = stats.mean_std()
    for name, moments in merged["stats"].items():
        np.testing.assert_allclose(moments["mean"], expected[name]["mean"], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(moments["std"], expected[name]["std"], rtol=1e-9, atol=1e-12)

    dm = ShardDataModule(str(out), batch_size=8, num_workers=0, keys=["proprio", "velocity", "action", "next_force"])
    rows = list(dm.dataset("train", ordered=True).every_sample())
    assert len(rows) == train["samples"]

    # a model fitted on the merged data is refused the recording's seed for control
    run_dir = tmp_path / "run"
    assert main(fit_args("proprio", out, run_dir, "--model.init_args.network.inputs", "[proprio, velocity]",
                         "--trainer.max_epochs", "1")) == 0
    ckpt = str(run_dir / "checkpoints" / "last.ckpt")
    assert main(["control", "--ckpt_path", ckpt, "--task", "touch", "--seed", "2", "--quiet"]) == 2
    assert "seed 2 made training data" in capsys.readouterr().err


def test_merge_refuses_what_does_not_fit(tiny_data, recorded, tmp_path, capsys):
    root, recording, _ = recorded
    other = tmp_path / "other"
    other.mkdir()
    for path in root.rglob("*"):
        if path.is_file():
            target = other / path.relative_to(root)
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(path.read_bytes())
    changed = json.loads((other / RECORDING).read_text())
    changed["sim"]["finger"]["stiffness"] *= 2
    (other / RECORDING).write_text(json.dumps(changed))
    assert main(["data", "merge", str(tiny_data), str(other), "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err
    assert "another scene" in err and "sim.finger.stiffness" in err

    (other / RECORDING).write_text(json.dumps(recording))
    first = other / recording["shards"][0]["name"]
    data = bytearray(first.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one byte of a sample's array
    first.write_bytes(bytes(data))
    assert main(["data", "merge", str(tiny_data), str(other), "--out", str(tmp_path / "b")]) == 2
    assert "not as recorded" in capsys.readouterr().err
    assert not (tmp_path / "b" / "dataset.json").exists()

    out = tmp_path / "c"
    assert main(["data", "merge", str(tiny_data), str(root), "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["data", "merge", str(tiny_data), str(root), "--out", str(out)]) == 2
    assert "not empty" in capsys.readouterr().err
    assert main(["data", "--config", "tests/conf/data_tiny.yaml", "--out", str(out), "--quiet"]) == 2
    assert "vtp data merge" in capsys.readouterr().err
    assert main(["data", "merge", str(tiny_data), str(tmp_path), "--out", str(tmp_path / "d")]) == 2
    assert "not a finished `vtp control --record` folder" in capsys.readouterr().err
