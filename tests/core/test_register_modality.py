"""A modality of a robot's own, registered from this file alone (no edit to vtp/): a 6-axis wrist force-torque
sensor, "wrench" (N and N*m), written through DatasetWriter, then fitted, tested, predicted and exported by the
real CLI in this process, with the wrench as an input and an output."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from inference.test_predictor import TOLERANCE, split_samples

from vtp import Predictor
from vtp.core import ModalitySpec, register_modality, unregister_modality
from vtp.core.layout import Channels, Layout
from vtp.core.modalities import unit_text
from vtp.data import DatasetWriter
from vtp.data.normalization import Statistics
from vtp.inference.export import load_exported
from vtp.training.prediction_writer import load_predictions

from conftest import CONF, run_vtp

WRENCH = ModalitySpec("wrench", file="wrench.npy", next_file="next_wrench.npy", input=True, output=True,
                      persistence=True, optional_vector=True, encoder="mlp", decoder="mlp")
JOINTS = 4
WRENCH_CHANNELS = Channels(("fx", "fy", "fz", "tx", "ty", "tz"), ("N",) * 3 + ("N*m",) * 3)


@pytest.fixture(scope="module")
def wrench():
    """The wrench registered for this module's tests, and gone after them."""
    register_modality(WRENCH)
    yield WRENCH
    unregister_modality(WRENCH.name)


def arm(proprio_units: tuple[str, ...] = ("rad",) * JOINTS) -> Layout:
    """A 4-joint arm with a wrist force-torque sensor and no camera, touch or flow."""
    names = tuple(f"j{i}" for i in range(len(proprio_units)))
    return Layout(Channels(names, proprio_units), Channels.named("dj", JOINTS, "rad"),
                  vectors={"wrench": WRENCH_CHANNELS}, commanded=tuple(range(JOINTS)), robot="arm with a wrist sensor")


def episode(rng: np.random.Generator, steps: int) -> dict[str, np.ndarray]:
    """One episode in the T+1 form: the wrench follows the joints, as a load on the wrist does."""
    action = rng.normal(0, 0.05, (steps, JOINTS))
    proprio = np.concatenate([rng.normal(0, 0.3, (1, JOINTS)), action], 0).cumsum(0)
    force = 5.0 * np.sin(proprio[:, :3]) + rng.normal(0, 0.1, (steps + 1, 3))
    torque = 0.3 * np.cos(proprio[:, 1:]) + rng.normal(0, 0.01, (steps + 1, 3))
    return {"proprio": proprio, "action": action, "wrench": np.concatenate([force, torque], 1)}


@pytest.fixture(scope="module")
def wrench_data(wrench, tmp_path_factory):
    out = tmp_path_factory.mktemp("wrench") / "data"
    rng = np.random.default_rng(0)
    with DatasetWriter(out, arm(), seed=0, shard_size=16, min_shards=1) as writer:
        for e in range(20):
            writer.add_episode(episode(rng, 8), episode=e)
    return out


def test_a_registered_sensor_is_held_by_the_layout_and_written_with_its_statistics(wrench_data):
    manifest = json.loads((wrench_data / "dataset.json").read_text())
    layout = Layout.from_json(manifest["modalities"])
    assert layout == arm() and layout.dims["wrench"] == 6 and layout.channel_names("wrench")[3] == "tx"
    assert manifest["keys"]["wrench.npy"] == manifest["keys"]["next_wrench.npy"] == {"dtype": "float32", "shape": [6]}
    assert len(manifest["stats"]["wrench"]["std"]) == 6
    assert unit_text("wrench", layout) == "N, N*m"
    stats = Statistics(layout, manifest["stats"])
    assert stats.modalities == ["proprio", "action", "wrench"]


def test_a_model_takes_and_predicts_the_registered_sensor_through_the_cli(wrench_data, tmp_path, capsys):
    data, runs = str(wrench_data), ["--trainer.logger.init_args.save_dir", str(tmp_path / "runs")]
    model = ["--model.init_args.network.inputs", "[proprio, wrench]",
             "--model.init_args.network.outputs", "[proprio, wrench]"]
    capsys.readouterr()
    run_vtp(["fit", "--config", str(CONF / "proprio.yaml"), "--data.init_args.root", data, *model, *runs,
             "--checkpoint.dirpath", str(tmp_path / "ckpt"), "--test_after_fit", "true"])
    assert "N*m" in capsys.readouterr().out  # the test table names the sensor's units
    metrics = json.loads(next((tmp_path / "runs").rglob("test_metrics.json")).read_text())
    assert math.isfinite(metrics["test/rmse_wrench"])
    assert math.isfinite(metrics["test/rmse_wrench_N"]) and math.isfinite(metrics["test/rmse_wrench_Nm"])
    assert math.isfinite(metrics["test/baseline_rmse_wrench"])  # persistence: the wrench at t
    ckpt = str(tmp_path / "ckpt" / "last.ckpt")

    predictions = str(tmp_path / "predictions.npz")
    run_vtp(["predict", "--config", str(CONF / "proprio.yaml"), "--data.init_args.root", data, *model, *runs,
             "--ckpt_path", ckpt, "--predictions", predictions])
    written = load_predictions(predictions)
    assert written["next_wrench"].shape[1:] == (6,) and written["next_proprio"].shape[1:] == (JOINTS,)

    onnx = str(tmp_path / "model.onnx")
    run_vtp(["export", "--ckpt_path", ckpt, "--out", onnx])
    predictor = Predictor.from_checkpoint(ckpt)
    assert predictor.inputs == ["proprio", "wrench", "action"]
    assert "next_wrench" in predictor.outputs
    _, inputs = split_samples(wrench_data, predictor)
    got, expected = load_exported(onnx)(**inputs), predictor.predict(**inputs)
    assert set(got) == set(expected)
    assert max(float(np.abs(got[k] - expected[k]).max()) for k in expected) <= TOLERANCE
    np.testing.assert_allclose(expected["next_wrench"], written["next_wrench"], atol=1e-5)


def test_the_predictor_names_the_registered_sensor_s_units(wrench_data, fitted):
    ckpt = fitted("proprio", wrench_data, "--model.init_args.network.inputs", "[proprio, wrench]",
                  "--model.init_args.network.outputs", "[proprio, wrench]", "--trainer.max_epochs", "1")
    predictor = Predictor.from_checkpoint(ckpt)
    _, inputs = split_samples(wrench_data, predictor)
    one = {k: v[0] for k, v in inputs.items()}
    one["wrench"] = one["wrench"] * 1000.0  # mN*m for N*m, say
    with pytest.raises(ValueError, match=r"wrench at sample 0, channel \d \((fx|fy|fz|tx|ty|tz)\) .* is in N"):
        predictor.predict(**one)


def test_proprio_in_rad_and_rad_s_is_said_so_in_the_test_table_and_the_predictor_s_messages(wrench, tmp_path,
                                                                                            capsys):
    out, rng = tmp_path / "rates", np.random.default_rng(1)
    with DatasetWriter(out, arm(("rad", "rad", "rad/s", "rad/s")), seed=0, shard_size=16, min_shards=1) as writer:
        for e in range(20):
            writer.add_episode(episode(rng, 8), episode=e)
    capsys.readouterr()
    run_vtp(["fit", "--config", str(CONF / "proprio.yaml"), "--data.init_args.root", str(out),
             "--model.init_args.network.outputs", "[proprio]", "--trainer.max_epochs", "1",
             "--trainer.logger.init_args.save_dir", str(tmp_path / "runs"), "--checkpoint.dirpath",
             str(tmp_path / "ckpt"), "--test_after_fit", "true"])
    table = capsys.readouterr().out
    assert "rad/s" in table and "rad, m" not in table
    predictor = Predictor.from_checkpoint(tmp_path / "ckpt" / "last.ckpt")
    _, inputs = split_samples(out, predictor)
    one = {k: v[0] for k, v in inputs.items()}
    one["proprio"] = one["proprio"] * np.array([1, 1, 1, 1000], np.float32)  # j3 in mrad/s, say
    with pytest.raises(ValueError, match=r"proprio at sample 0, channel 3 \(j3\) .*: j3 is in rad/s"):
        predictor.predict(**one)
