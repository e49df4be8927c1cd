"""The shipped recipe on another lab's robot: configs/{proprio,vision_prop,vision_prop_flow}.yaml fit first try on
a robot from another physics engine imported from robomimic's HDF5 layout (2 joints with their rates, 2 touch
sensors, a 64x64 camera, normalised torques at 50 Hz), turning off what its data cannot train, one line each; on our
simulated finger they are what they were; and a number the data cannot serve is refused in one line naming the
fix, before anything is written."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from cli.test_faults import error_line, folder_sha, vtp

from vtp import Predictor
from vtp.core.layout import Layout
from vtp.inference.predictor import InputError
from vtp.model.checkpoint import read_checkpoint
from vtp.model.cvae import CVAEConfig
from vtp.model.heads import Heads
from vtp.model.module import PerceptionModule
from vtp.training.lightning_cli import run_lightning

from conftest import REPO, missing_in_ci, run_vtp

CONFIGS = REPO / "configs"
CASES = ("proprio", "vision_prop", "vision_prop_flow")
OUR_FINGER = {"proprio": (1.0, 10.0, 0.5), "vision_prop": (1.0, 30.0, 0.5), "vision_prop_flow": (1.0, 30.0, 0.5)}

# what the fit says it turned off on the imported robot, {root} its folder
OFF = [
    "vtp fit: the distance head is off: {root} holds no object_distance.npy (each force sensor's distance to the "
    "nearest object, which vtp's simulator records); set --model.init_args.network.heads.distance_weight 0 to "
    "silence this",
    "vtp fit: the mirror images are off: the layout of {root} declares no mirror image (dataset.json's "
    "modalities.mirror: the sign of each proprio and action channel in it); set --model.init_args.mirror 0 to "
    "silence this",
]
MAPPING = {"robot": "two-joint finger, another engine", "control_hz": 50,
           "proprio": {"keys": ["joint_pos", "joint_vel"], "units": {"joint_pos": "rad", "joint_vel": "rad/s"}},
           "action": {"key": "torque", "units": "1"},
           "force": {"key": "touch", "units": "N", "low": 0},  # a touch sensor reads no pull
           "image": {"key": "agentview_image"}, "flow": "farneback", "split": "random", "min_shards": 1}


def settings(hparams) -> list:
    """The numbers a model's hyperparameters hold for the shipped configs' auto settings: the contact and
    distance heads' weights (in its network) and mirror."""
    return [hparams["network"]["heads"]["contact_weight"], hparams["network"]["heads"]["distance_weight"],
            hparams["mirror"]]


def write_robot(path: Path, episodes: int = 12, steps: int = 10) -> Path:
    """The robot's episodes in robomimic's layout: joint angles and rates, two touch forces (0 out of contact),
    the camera's moving pattern and the torques."""
    try:
        import h5py
    except ImportError:
        missing_in_ci("h5py is not installed (pip install '.[hdf5]')")
    rng = np.random.default_rng(0)
    v, u = np.mgrid[0:64, 0:64]
    with h5py.File(path, "w") as f:
        for n in range(episodes):
            angle = np.cumsum(rng.normal(0, 0.05, (steps + 1, 2)), 0)
            pattern = [np.stack([(u + 3 * t) % 64 * 4, (v + 2 * t) % 64 * 4, u * 0 + 90], -1) for t in range(steps + 1)]
            demo = f.create_group(f"data/demo_{n}")
            demo["obs/joint_pos"] = angle
            demo["obs/joint_vel"] = np.gradient(angle, axis=0) * 50
            demo["obs/touch"] = np.maximum(0.0, rng.normal(0.3, 1.0, (steps + 1, 2)))
            demo["obs/agentview_image"] = np.stack(pattern).astype(np.uint8)
            demo["torque"] = rng.uniform(-1, 1, (steps, 2))
    return path


@pytest.fixture(scope="module")
def imported(tmp_path_factory) -> Path:
    """The robot imported by `vtp data import` with MAPPING: 120 transitions, about 100 of them for training."""
    folder = tmp_path_factory.mktemp("another_lab")
    (folder / "map.yaml").write_text(yaml.safe_dump(MAPPING))
    run_vtp(["data", "import", "--format", "hdf5", str(write_robot(folder / "robot.hdf5")), "--mapping",
             str(folder / "map.yaml"), "--out", str(folder / "data"), "--quiet"])
    return folder / "data"


def shipped(case: str, data: Path, runs: Path, *extra: str) -> list[str]:
    """`vtp fit` of a shipped config on ``data``, writing under ``runs``: the test's own arguments are where it
    writes, one epoch, and the test after the fit."""
    return ["fit", "--config", str(CONFIGS / f"{case}.yaml"), "--data.init_args.root", str(data),
            "--trainer.logger.init_args.save_dir", str(runs), "--checkpoint.dirpath", str(runs / "checkpoints"),
            "--trainer.max_epochs", "1", "--trainer.enable_progress_bar", "false", "--test_after_fit", "true", *extra]


def settled(case: str, data: Path, runs: Path, *extra: str):
    """The model `vtp fit --config configs/CASE.yaml` builds for ``data``, its arguments parsed and every class
    instantiated, nothing run."""
    args = shipped(case, data, runs, *extra)[1:]
    return run_lightning([a for a in args if a not in ("--test_after_fit", "true")], run=False).model


@pytest.fixture(scope="module", params=CASES)
def fit_on_imported(request, imported, tmp_path_factory) -> tuple[str, Path, str]:
    """(case, its run folder, what the fit printed) of each shipped config fitted on the imported robot."""
    runs, printed = tmp_path_factory.mktemp(f"shipped_{request.param}"), io.StringIO()
    with contextlib.redirect_stdout(printed):
        run_vtp(shipped(request.param, imported, runs))
    return request.param, runs, printed.getvalue()


def test_each_shipped_config_fits_the_imported_robot_first_try(fit_on_imported, imported):
    case, runs, out = fit_on_imported
    said = [line for line in out.splitlines() if line.startswith("vtp fit: ")]
    assert said == [line.format(root=imported) for line in OFF]  # once each, what was turned off and why
    assert "| force | N |" in out  # tested after the fit
    hparams = read_checkpoint(runs / "checkpoints" / "last.ckpt")["hyper_parameters"]
    assert settings(hparams) == [1.0, 0.0, 0.0]  # the contact head: the data hold force
    metrics = json.loads(next(runs.rglob("test_metrics.json")).read_text())
    assert np.isfinite(metrics["test/rmse_force"]) and np.isfinite(metrics["test/contact_bce"])
    assert "test/distance_mse" not in metrics


@pytest.mark.parametrize("case", CASES)
def test_on_our_finger_the_shipped_configs_are_what_they_were(case, tiny_data, tmp_path, capsys):
    """auto is the number the configs held before (the checkpoint's hyperparameters, and so the fit, the same),
    and nothing is said."""
    capsys.readouterr()
    model = settled(case, tiny_data, tmp_path / "runs")
    assert tuple(settings(model.hparams)) == OUR_FINGER[case]
    assert model.heads.contact_weight == 1.0 and model.heads.distance_weight == OUR_FINGER[case][1]
    assert "vtp fit" not in capsys.readouterr().out
    assert not (tmp_path / "runs").exists()


def test_auto_is_off_where_the_outputs_or_the_scene_do_not_allow_it(imported, tiny_variant, tmp_path, capsys):
    capsys.readouterr()
    model = settled("proprio", imported, tmp_path, "--model.init_args.network.outputs", "[proprio]")
    assert settings(model.hparams)[0] == 0.0 and model.heads.contact_weight == 0.0
    assert ("vtp fit: the contact head is off: it is the force prediction's, and force is not among the outputs "
            "['proprio']; set --model.init_args.network.heads.contact_weight 0 to silence this"
            ) in capsys.readouterr().out.splitlines()

    lopsided = tiny_variant(episodes=3, steps=4, shard_size=4, min_shards=1, sim={"arm": {"q1_range": [-0.5, 1.0]}})
    model = settled("proprio", lopsided, tmp_path)
    assert (model.hparams.mirror, settings(model.hparams)[1]) == (0.0, 10.0)
    assert capsys.readouterr().out.splitlines() == [
        f"vtp fit: the mirror images are off: the scene of {lopsided} is not mirror-symmetric across the x-z plane "
        "(vtp/data/mirror.py): its dataset.json says arm.q1_range [-0.5, 1.0] is not symmetric about 0 (boxes and "
        "waypoints are drawn from it); set --model.init_args.mirror 0 to silence this"]


def test_the_predictor_says_what_velocity_is_where_it_asks_for_it(fit_on_imported):
    case, runs, _ = fit_on_imported
    predictor = Predictor.from_checkpoint(runs / "checkpoints" / "last.ckpt")
    given = {k: v for k, v in predictor.example_inputs(2).items() if k != "velocity"}
    with pytest.raises(InputError) as err:
        predictor.predict(**given)
    takes = "(proprio, velocity, action)" if case == "proprio" else "(rgb, proprio, velocity, action)"
    unit = next(s.unit for s in predictor.specs if s.name == "velocity")  # the robot's units, per step
    assert "per step" in unit
    assert str(err.value) == (
        "missing input 'velocity': float32 [4] (one sample) or float32 [B, 4] (a batch), proprio_t - proprio_t-1: "
        f"each proprio channel's change over the last step, in {unit} (0 at an episode's first step), as the "
        f"training data's velocity; give velocity=proprio - previous_proprio; this model takes {takes}")
    assert predictor.predict(**given, velocity=np.zeros((2, 4), np.float32))["next_force"].min() >= 0  # in range


def test_auto_in_python_is_settled_by_the_layout(imported):
    layout = Layout.from_json(json.loads((imported / "dataset.json").read_text())["modalities"])
    network = CVAEConfig(["vision", "proprio"], ["proprio", "force"], hidden_dim=16, latent_dim=4, code_dim=4,
                         cnn_channels=[4, 4, 4, 4], heads=Heads(contact_weight="auto", distance_weight="auto"))
    module = PerceptionModule(network, mirror="auto", layout=layout.to_json())
    assert settings(module.hparams) == [1.0, 0.0, 0.0]
    assert module.model.contact_head is not None and module.model.distance_head is None


@pytest.mark.parametrize("extra, says", [
    (("--model.init_args.network.heads.distance_weight", "30"),
     "distance_weight 30.0 asks for the distance head, and {root} (two-joint finger, another engine: proprio 4, "
     "action 2, force 2, camera 64x64, flow) holds no object_distance.npy (each force sensor's distance to the "
     "nearest object, which vtp's simulator records): set --model.init_args.network.heads.distance_weight 0 "
     "(or auto: the head where the data allow it)"),
    (("--model.init_args.mirror", "0.5"),
     "mirror 0.5 needs the robot's mirror image, and the layout of {root} declares no mirror image (dataset.json's "
     "modalities.mirror: the sign of each proprio and action channel in it): train with --model.init_args.mirror 0 "
     "(or auto: mirror images where the data have them)"),
    (("--model.init_args.network.outputs", "[proprio]", "--model.init_args.network.heads.contact_weight", "1"),
     "contact_weight 1.0 asks for the contact head, and it is the force prediction's, and force is not among the "
     "outputs ['proprio']: set --model.init_args.network.heads.contact_weight 0 "
     "(or auto: the head where the data allow it)"),
], ids=["distance", "mirror", "contact"])
def test_a_number_the_data_cannot_serve_is_refused_naming_the_fix(extra, says, imported, tmp_path, capsys):
    before = folder_sha(imported)
    code, err = vtp(shipped("vision_prop", imported, tmp_path / "runs", *extra), capsys)
    assert code == 2, err
    assert error_line(err, "vtp fit:") == "vtp fit: error: " + says.format(root=imported)
    assert folder_sha(imported) == before and not (tmp_path / "runs").exists()
