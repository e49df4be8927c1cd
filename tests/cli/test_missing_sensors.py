"""A robot without a force sensor or a camera: vtp trains the model its data allow, and refuses the one that
asks for a sensor it lacks, naming it, in one line (docs/guides/own-robot.md, "A missing sensor")."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vtp.core.layout import generic_layout
from vtp.data import DatasetWriter

from conftest import fit_args, run_vtp, vtp_stderr

PROPRIO_ONLY = ("--model.init_args.network.outputs", "[proprio]", "--trainer.max_epochs", "1")


@pytest.fixture(scope="module")
def bare_robot(tmp_path_factory):
    """Twelve episodes of a 5-joint arm with proprioception and an action alone (a smooth random walk)."""
    root = tmp_path_factory.mktemp("bare") / "data"
    rng = np.random.default_rng(0)
    layout = generic_layout(5, 2, None, None, False, units={"proprio": "rad", "action": "rad"})
    with DatasetWriter(root, layout, min_shards=1, progress=False) as writer:
        for _ in range(12):
            action = rng.normal(scale=0.05, size=(10, 2))
            start = rng.normal(scale=0.3, size=5)
            steps = np.concatenate([np.zeros((1, 2)), np.cumsum(action, 0)])
            proprio = start + np.concatenate([steps, np.sin(steps), steps[:, :1]], 1)
            writer.add_episode({"proprio": proprio.astype(np.float32), "action": action.astype(np.float32)})
    return root


def test_a_robot_without_force_or_camera_trains_on_what_it_has(bare_robot, tmp_path):
    run_vtp(fit_args("proprio", bare_robot, tmp_path, *PROPRIO_ONLY, "--test_after_fit", "true"))
    metrics = json.loads(next(tmp_path.glob("*/version_0/test_metrics.json")).read_text())
    assert {"test/rmse_proprio", "test/baseline_rmse_proprio", "test/rmse_proprio/proprio04"} <= set(metrics)
    assert not any("force" in k for k in metrics)


@pytest.mark.parametrize("config, extra, missing", [
    ("proprio", (), "output modalities ['force']"),  # the tiny config predicts force
    ("vision_prop", PROPRIO_ONLY, "input modalities ['vision']"),
])
def test_a_model_that_needs_a_missing_sensor_is_refused_naming_it(bare_robot, tmp_path, capsys, config, extra, missing):
    code, err = vtp_stderr(fit_args(config, bare_robot, tmp_path, *extra), True, capsys)
    assert code == 2, err
    line = err.strip().splitlines()[-1]
    assert missing in line and "are not in this robot's data" in line and len(err.strip().splitlines()) == 1
    assert not list(tmp_path.rglob("*.ckpt"))
