"""A robot from another physics engine: the MuJoCo finger of docs/results/mujoco_finger (three torque-driven
hinges, a touch sensor per link, a 64x64 camera, pressing a free box), recorded by its record.py through
vtp's DatasetWriter, then fitted, tested, predicted and exported with the shipped configs as they are, only
the budget made tiny. Skipped without mujoco (`pip install '.[mujoco]'`), failed in CI."""

from __future__ import annotations

import importlib.util
import json
import math

import numpy as np
import pytest
from cli.test_faults import error_line, folder_sha
from inference.test_predictor import TOLERANCE, split_samples

from vtp import Predictor
from vtp.core.layout import Channels, Layout
from vtp.inference.export import load_exported
from vtp.training.prediction_writer import load_predictions

from conftest import REPO, missing_in_ci, run_vtp, start_scripts

FOLDER = REPO / "docs" / "results" / "mujoco_finger"
RECORD = FOLDER / "record.py"
TINY = ["--episodes", "6", "--steps", "6", "--min_shards", "1", "--quiet"]  # train 4, val 1, test 1 episodes
# the budget only: the shipped configs' model, heads and recipe as they are
BUDGET = ["--trainer.max_epochs", "1", "--data.init_args.batch_size", "8", "--data.init_args.num_workers", "0",
          "--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false"]


@pytest.fixture(scope="module")
def recorder():
    """record.py as a module, for the cases it refuses (in this process: no seconds to import vtp again)."""
    if importlib.util.find_spec("mujoco") is None:
        missing_in_ci("mujoco is not installed: pip install '.[mujoco]'")
    spec = importlib.util.spec_from_file_location("mujoco_finger_record", RECORD)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def recorded(recorder, tmp_path_factory):
    """The tiny recording twice with one seed, and once with another, each by record.py in a process of its own
    started in the repository root, as its usage line says."""
    folder = tmp_path_factory.mktemp("mujoco_finger")
    seeds = {"data": 0, "again": 0, "other": 1}
    runs = start_scripts({name: [RECORD, "--out", folder / name, "--seed", seed, *TINY]
                          for name, seed in seeds.items()})
    for name, run in runs.items():
        proc = run.result()
        assert proc.returncode == 0, f"{name}: {proc.stderr[-3000:]}"
    return {name: folder / name for name in seeds}


def test_the_recording_holds_the_robots_layout_and_a_seed_repeats_it(recorded):
    manifest = json.loads((recorded["data"] / "dataset.json").read_text())
    layout = Layout.from_json(manifest["modalities"])
    assert layout.proprio == Channels(("j1", "j2", "j3", "j1_rate", "j2_rate", "j3_rate"),
                                      ("rad",) * 3 + ("rad/s",) * 3)
    assert layout.action == Channels(("motor1", "motor2", "motor3"), ("1",) * 3)
    assert layout.force == Channels(("touch1", "touch2", "touch3"), ("N",) * 3, low=(0.0,) * 3)  # a touch is >= 0
    assert (layout.image_size, layout.flow, layout.mirror, layout.partner) == (64, True, None, False)
    assert manifest["control_hz"] == 50 and manifest["simulator"]["engine"] == "mujoco"
    assert [manifest["splits"][s]["samples"] for s in ("train", "val", "test")] == [24, 6, 6]
    assert 0 < manifest["contact_share"] < 1
    run_vtp(["data", "verify", str(recorded["data"])])
    shards = {name: [manifest["splits"][s]["shard_sha256"] for s in manifest["splits"]] for name, manifest in (
        (name, json.loads((folder / "dataset.json").read_text())) for name, folder in recorded.items())}
    assert shards["again"] == shards["data"] != shards["other"]


# vision_prop_flow takes every part of the robot (camera, flow, touch); the other two are in the slow suite, and
# tests/training/test_adaptive_recipe.py fits all three on an imported robot by default
@pytest.mark.parametrize("config", [pytest.param("proprio", marks=pytest.mark.slow),
                                    pytest.param("vision_prop", marks=pytest.mark.slow), "vision_prop_flow"])
def test_the_shipped_configs_fit_test_predict_and_export_the_mujoco_finger(config, recorded, tmp_path, capsys):
    data, shipped = str(recorded["data"]), str(REPO / "configs" / f"{config}.yaml")
    before = folder_sha(data)
    runs = ["--trainer.logger.init_args.save_dir", str(tmp_path / "runs")]
    capsys.readouterr()
    run_vtp(["fit", "--config", shipped, "--data.init_args.root", data, *BUDGET, *runs,
             "--checkpoint.dirpath", str(tmp_path / "ckpt"), "--test_after_fit", "true"])
    assert "rad/s" in capsys.readouterr().out  # the test table names this robot's units
    metrics = json.loads(next((tmp_path / "runs").rglob("test_metrics.json")).read_text())
    assert math.isfinite(metrics["test/rmse_force"])
    ckpt = str(tmp_path / "ckpt" / "last.ckpt")

    run_vtp(["test", "--config", shipped, "--data.init_args.root", data, "--ckpt_path", ckpt, *BUDGET, *runs])
    predictions = str(tmp_path / "predictions.npz")
    run_vtp(["predict", "--config", shipped, "--data.init_args.root", data, "--ckpt_path", ckpt, *BUDGET, *runs,
             "--predictions", predictions])
    written = load_predictions(predictions)
    assert written["next_proprio"].shape == (6, 6) and written["next_force"].shape == (6, 3)
    assert (written["next_force"] >= 0).all()  # within the touch sensors' declared range
    assert ("flow" in written) == (config == "vision_prop_flow")

    model = str(tmp_path / "model.onnx")
    run_vtp(["export", "--ckpt_path", ckpt, "--out", model])
    predictor = Predictor.from_checkpoint(ckpt)
    _, inputs = split_samples(data, predictor)
    got, expected = load_exported(model)(**inputs), predictor.predict(**inputs)
    assert set(got) == set(expected)
    assert max(float(np.abs(got[k] - expected[k]).max()) for k in expected) <= TOLERANCE
    assert folder_sha(data) == before


def test_record_refuses_an_out_that_is_not_a_dataset_in_one_line(recorder, tmp_path, capsys):
    sha = folder_sha(FOLDER)
    code, err = recorder_run(recorder, ["--out", FOLDER, "--overwrite", *TINY], capsys)
    assert code == 2
    assert error_line(err, "record.py: error:") == (
        f"record.py: error: {FOLDER} holds files but no dataset.json: it is not a vtp dataset, so it is not "
        "replaced; name another --out")
    assert folder_sha(FOLDER) == sha


def test_record_refuses_too_few_episodes_for_three_splits_in_one_line(recorder, tmp_path, capsys):
    code, err = recorder_run(recorder, ["--out", tmp_path / "data", "--episodes", "2"], capsys)
    assert code == 2
    assert error_line(err, "record.py: error:") == (
        "record.py: error: argument --episodes: must be at least 3, got 2 (`record.py --help` lists the options)")
    assert not (tmp_path / "data").exists()


def test_record_without_the_camera_writes_no_images(recorder, tmp_path, capsys):
    assert recorder_run(recorder, ["--out", tmp_path / "data", "--no_camera", *TINY], capsys)[0] == 0
    layout = Layout.from_json(json.loads((tmp_path / "data" / "dataset.json").read_text())["modalities"])
    assert (layout.image_size, layout.flow, len(layout.proprio), len(layout.force)) == (None, False, 6, 3)


def recorder_run(recorder, argv: list, capsys) -> tuple[int, str]:
    """record.py's main(ARGV) in this process: its exit status and stderr (argparse's exit included)."""
    capsys.readouterr()
    try:
        code = recorder.main([str(a) for a in argv])
    except SystemExit as stop:
        code = stop.code
    return code, capsys.readouterr().err

