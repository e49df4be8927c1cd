"""Another lab's robot in every printout: its units, its sensors' names, its rate and its scene.

The robot: two joints whose proprioception is each joint's angle (rad) and rate (rad/s), a normalised torque
action (unitless) at 50 Hz, two touch pads (N), no camera and no boxes, written through DatasetWriter. Its test
table, test_metrics.json, baselines, data curve, preview axes and the Predictor's messages must speak of rad and
rad/s and of its pads; our simulated finger keeps its pooled proprio RMSE beside its new unit groups."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from cli.test_faults import error_line, folder_sha, vtp

from vtp import Predictor
from vtp.analysis.latent import table1_markdown
from vtp.core.layout import Channels, Layout
from vtp.data import DatasetWriter
from vtp.data.dataset_layout import layout_of
from vtp.data.preview import axis_labels
from vtp.inference.predictor import InputError
from vtp.study.report import table1
from vtp.study.summary import METRICS, summarize

from conftest import run_vtp

ANGLES, RATES, PADS = ("j0", "j1"), ("j0_rate", "j1_rate"), ("left_pad", "right_pad")
HZ = 50
ROBOT = "their two-joint gripper"
FIT = ("--trainer.max_epochs", "1", "--test_after_fit", "true")


def their_layout() -> Layout:
    return Layout(Channels(ANGLES + RATES, ("rad", "rad", "rad/s", "rad/s")), Channels(("tau0", "tau1"), ("1", "1")),
                  Channels(PADS, ("N", "N")), robot=ROBOT)


@pytest.fixture(scope="module")
def their_robot(tmp_path_factory) -> Path:
    """16 episodes of 12 steps: torques drive the rates, the rates the angles; a pad pushes back past 0.3 rad.
    `vtp baselines` fitted into the data folder, as `vtp test` prints a model beside them."""
    root = tmp_path_factory.mktemp("their_robot") / "data"
    rng = np.random.default_rng(0)
    with DatasetWriter(root, their_layout(), min_shards=1, source={"control_hz": HZ}) as writer:
        for _ in range(16):
            torque = rng.uniform(-1, 1, (12, 2))
            angle, rate = [rng.normal(0, 0.2, 2)], [np.zeros(2)]
            for tau in torque:
                rate.append(0.8 * rate[-1] + 2.0 * tau)
                angle.append(angle[-1] + rate[-1] / HZ)
            angle, rate = np.array(angle), np.array(rate)
            force = np.clip(angle - 0.3, 0, None) * 40 + np.clip(-angle - 0.3, 0, None) * 40
            writer.add_episode({"proprio": np.concatenate([angle, rate], 1), "force": force, "action": torque})
    run_vtp(["baselines", "--data", str(root)])
    return root


@pytest.fixture(scope="module")
def their_fit(fitted, their_robot) -> Path:
    """The tiny proprio case fitted for one epoch on their robot and tested: its last.ckpt."""
    return fitted("proprio", their_robot, *FIT)


def test_metrics_json_holds_one_rmse_per_unit_and_the_test_table_prints_them(their_fit, their_robot, tmp_path, capsys):
    (written,) = their_fit.parents[1].rglob("test_metrics.json")
    metrics = json.loads(written.read_text())
    for stage in ("test/", "test/baseline_"):
        per_channel = {n: metrics[f"test/rmse_proprio/{n}"] for n in ANGLES + RATES} if stage == "test/" else None
        for suffix, names in (("rad", ANGLES), ("rad_s", RATES)):
            value = metrics[f"{stage}rmse_proprio_{suffix}"]
            assert math.isfinite(value)
            if per_channel:  # pooled over its own unit's channels only
                assert value == pytest.approx(math.sqrt(np.mean([per_channel[n] ** 2 for n in names])), rel=1e-4)
    assert metrics["test/rmse_proprio_rad"] < metrics["test/rmse_proprio"] < metrics["test/rmse_proprio_rad_s"]
    assert "test/rmse_proprio_m" not in metrics

    config = next(their_fit.parents[1].rglob("config.yaml"))
    capsys.readouterr()
    run_vtp(["test", "--config", str(config), "--ckpt_path", str(their_fit), "--data.init_args.root", str(their_robot),
             "--trainer.logger.init_args.save_dir", str(tmp_path / "test")])
    out = capsys.readouterr().out
    assert "| proprio angle | rad | " in out and "| proprio rate | rad/s | " in out and "| force | N | " in out
    assert "| proprio angle RMSE (rad) | proprio rate RMSE (rad/s) | force RMSE (N) |" in out  # beside the baselines
    assert "- next proprio angle: " in out and "- next proprio rate: " in out and " rad/s, " in out
    assert "rad, m" not in out and "rad and m" not in out and "box state" not in out
    assert "schema-2" not in out and "the data do not split the force by contact partner" in out


def test_tensorboard_has_a_panel_per_unit(their_fit):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags = set()
    for events in their_fit.parents[1].rglob("events.out.tfevents.*"):
        tags |= set(EventAccumulator(str(events), size_guidance={"scalars": 0}).Reload().Tags()["scalars"])
    for suffix in ("rad", "rad_s"):
        assert {f"train/rmse_proprio_{suffix}", f"val/rmse_proprio_{suffix}", f"val/baseline_rmse_proprio_{suffix}",
                f"hp/val_rmse_proprio_{suffix}"} <= tags, sorted(tags)
    assert {"val/rmse_proprio", "hp/val_rmse_proprio", "val/rmse_proprio/j1_rate"} <= tags
    assert not any(tag.endswith("rmse_proprio_m") for tag in tags)


def test_the_baselines_speak_of_their_units_and_of_no_boxes(their_robot, tmp_path, capsys):
    capsys.readouterr()
    run_vtp(["baselines", "--data", str(their_robot), "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert f"of {ROBOT}: proprio 4, action 2, force 2, no camera, without the contact partner" in out
    assert "vtp baselines: no privileged baselines: the samples' meta.json lists no boxes (boxes, box_poses" in out
    page = (tmp_path / "baselines.md").read_text()
    assert "| model | features | proprio angle RMSE (rad) | proprio rate RMSE (rad/s) | force RMSE (N) |" in page
    assert "box(es)" not in page and "schema-2" not in page and "rad and m" not in page
    assert "Per-partner metrics are absent: the data do not split the force by contact partner" in page
    result = json.loads((tmp_path / "baselines.json").read_text())
    mlp = result["models"]["mlp"]["metrics"]
    assert {"rmse_proprio", "rmse_proprio_rad", "rmse_proprio_rad_s"} <= set(mlp) and "rmse_proprio_m" not in mlp


def test_the_data_curve_has_a_column_per_unit(their_fit, their_robot, tmp_path, capsys):
    out = tmp_path / "curve"
    capsys.readouterr()
    assert vtp(["data-curve", their_fit.parents[1], their_robot, "--out", out], capsys)[0] == 0
    table = (out / "data_curve.md").read_text()
    head = next(line for line in table.splitlines() if line.startswith("| model | training samples |"))
    assert "| next-proprio angle RMSE (rad) | next-proprio rate RMSE (rad/s) |" in head
    assert "pooled" not in head and "rad, m" not in table
    curves = json.loads((out / "data_curve.json").read_text())["curves"]
    regressors = [g for g in curves if "contact" not in g["model"]]  # the rows that predict proprio
    assert {g["model"] for g in regressors} == {"vtp proprio", "MLP (proprio, action)",
                                                "MLP (proprio, velocity, action)"}
    assert all({"test/rmse_proprio_rad", "test/rmse_proprio_rad_s"} <= set(g["mean"]) for g in regressors)


def test_the_preview_times_its_steps_at_50_hz_and_names_its_pads(their_robot, tiny_data, capsys):
    manifest = json.loads((their_robot / "dataset.json").read_text())
    labels = axis_labels(manifest, layout_of(manifest))
    assert labels.time == "step (0.02 s at 50 Hz)"
    assert labels.sensors == list(PADS) and labels.sensor_axis == f"force sensor of {ROBOT}"
    ours = json.loads((tiny_data / "dataset.json").read_text())  # our simulator records its log_hz in its config
    assert axis_labels(ours, layout_of(ours)).time == "step (0.1 s at 10 Hz)"
    unrecorded = {k: v for k, v in manifest.items() if k != "control_hz"}
    assert axis_labels(unrecorded, layout_of(manifest)).time == "step (dataset.json records no control rate)"

    before = folder_sha(their_robot)
    assert vtp(["data", "preview", "--data", their_robot, "--out", their_robot.parent / "p.png"], capsys)[0] == 0
    assert (their_robot.parent / "p.png").stat().st_size > 1000  # a robot without a camera: the force panel alone
    shard = sorted(their_robot.glob("*.tar"))[0]
    code, err = vtp(["data", "preview", "--data", their_robot, "--out", shard], capsys)
    assert code == 2 and f"{shard}" in error_line(err, "vtp data preview:")
    assert folder_sha(their_robot) == before


def test_the_predictor_names_each_channel_s_unit(their_fit):
    predictor = Predictor.from_checkpoint(their_fit)
    inputs = predictor.example_inputs(2, seed=0)
    rate = inputs["proprio"].copy()
    rate[1, 3] = np.degrees(rate[1, 3]) * 1e4  # j1_rate in deg/s, and far off
    with pytest.raises(InputError, match=r"proprio at sample 1, channel 3 \(j1_rate\) is .*: j1_rate is in rad/s "):
        predictor.predict(**{**inputs, "proprio": rate})
    with pytest.raises(InputError, match=r"floating point in rad, rad/s; got int64$"):
        predictor.predict(**{**inputs, "proprio": inputs["proprio"].astype(np.int64)})
    with pytest.raises(InputError, match=r"floating point in unitless; got int64$"):
        predictor.predict(**{**inputs, "action": inputs["action"].astype(np.int64)})


def test_our_finger_keeps_its_pooled_proprio_rmse_beside_its_unit_groups(next_distance_checkpoint):
    """The simulated finger's proprio is in rad (the finger's joints and q1) and m (q2, q3): its pooled RMSE and
    the per-joint ones stay as they were, the unit groups beside them."""
    (written,) = next_distance_checkpoint.parents[1].rglob("test_metrics.json")
    metrics = json.loads(written.read_text())
    names = [k.removeprefix("test/rmse_proprio/") for k in metrics if k.startswith("test/rmse_proprio/")]
    assert len(names) == 23 and {"q1", "q2", "q3"} <= set(names)
    squares = {n: metrics[f"test/rmse_proprio/{n}"] ** 2 for n in names}
    assert metrics["test/rmse_proprio"] == pytest.approx(math.sqrt(np.mean(list(squares.values()))), rel=1e-4)
    assert metrics["test/rmse_proprio_m"] == pytest.approx(math.sqrt((squares["q2"] + squares["q3"]) / 2), rel=1e-4)
    rad = [v for n, v in squares.items() if n not in ("q2", "q3")]
    assert metrics["test/rmse_proprio_rad"] == pytest.approx(math.sqrt(np.mean(rad)), rel=1e-4)


def test_table1_gives_the_conditioned_mi_where_the_gain_over_an_encoded_mi_of_0_is_undefined():
    """An encoded MI of 0 (the estimator clips it there) leaves no gain in percent: the cell says so and gives the
    conditioned MI, in `vtp analyze latent`'s table1.md and in `vtp report`'s."""
    mi = {"mi_encoded": 0.0, "mi_conditioned": 0.05, "gain_percent": None}
    md = table1_markdown({"hparams": {"latent_dim": 8, "inputs": ["proprio"], "outputs": ["proprio", "force"]},
                          "mi": mi, "force_summary": "total", "split": "test", "n_samples": 24})
    assert "| undefined: encoded MI 0, conditioned MI 0.05 | conditioned |" in md and "n/a" not in md
    rows = [{"trial": seed, "case": "proprio", "latent_dim": 8, "seed": seed, "run_dir": "", "checkpoint": "",
             **{key: 0.1 for key in METRICS if key.startswith("test/")}, "mi_encoded": 0.0,
             "mi_conditioned": 0.04 + 0.02 * seed, "mi_gain_percent": None} for seed in range(2)]
    md, _ = table1(summarize(rows))
    assert "| only proprioception | conditioned gain % | undefined: encoded MI 0, conditioned 0.050 |" in md
