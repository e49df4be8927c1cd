"""The data's random walk (vtp.sim.policy): held presses (dwell) and presses on a box's top (press)."""

from __future__ import annotations

import math
from itertools import groupby

import numpy as np
import pytest

from vtp.core.config import ConfigError
from vtp.data.config import load_data_config
from vtp.sim.config import ArmConfig, PolicyConfig, SimConfig
from vtp.sim.episode import Simulation
from vtp.sim.policy import WaypointPolicy

ARM = ArmConfig()


def _walk(policy: WaypointPolicy, steps: int) -> np.ndarray:
    command, actions = np.array(ARM.initial, dtype=np.float64), []
    for _ in range(steps):
        action = policy(command)
        command = command + action
        actions.append(action)
    return np.array(actions)


def test_a_reached_waypoint_is_held_for_its_dwell():
    cfg = PolicyConfig(noise=(0.0, 0.0, 0.0), hold_prob=0.0, object_bias=0.0, dwell_prob=1.0, dwell_steps=(4, 4))
    actions = _walk(WaypointPolicy(ARM, cfg, np.random.default_rng(0)), 60)
    still = np.abs(actions).max(axis=1) == 0
    runs = [len(list(group)) for held, group in groupby(still) if held]
    assert runs and all(r == 4 for r in runs[:-1]) and runs[-1] <= 4  # each reached waypoint held 4 intervals
    plain = _walk(WaypointPolicy(ARM, PolicyConfig(noise=(0.0, 0.0, 0.0), hold_prob=0.0, object_bias=0.0),
                                 np.random.default_rng(0)), 60)
    assert not (np.abs(plain).max(axis=1) == 0).any()


def test_a_press_waypoint_commands_the_tip_below_the_box_top():
    touch = 0.40  # q2 at which the tip meets the box's top
    cfg = PolicyConfig(object_bias=1.0, object_jitter=0.0, press_prob=1.0, press_depth=(0.01, 0.01))
    policy = WaypointPolicy(ARM, cfg, np.random.default_rng(0), targets=lambda: [(0.4, 0.1, touch)])
    assert policy.waypoint[1] == pytest.approx(touch - 0.01)
    assert policy.waypoint[0] == pytest.approx(math.atan2(0.1, 0.4))
    assert policy.waypoint[2] == pytest.approx(math.hypot(0.4, 0.1))


def test_the_box_target_height_puts_the_hanging_tip_on_the_box_top():
    sim = Simulation(SimConfig())
    sim.reset(np.random.default_rng(3))
    (x, y, touch), box = sim.box_targets()[0], sim.boxes[0]
    sim.robot.reset((math.atan2(y, x), touch, math.hypot(x, y)))
    assert sim.robot.tip_position()[2] == pytest.approx(2 * box.half_extents[2], abs=1e-6)
    sim.close()


def test_control_data_config_turns_dwell_and_press_on(tmp_path):
    cfg = load_data_config("configs/data/control.yaml")
    assert cfg.sim.policy.dwell_prob > 0 and cfg.sim.policy.press_prob > 0
    bad = tmp_path / "bad.yaml"
    bad.write_text("sim:\n  policy:\n    dwell_steps: [5, 2]\n")
    with pytest.raises(ConfigError, match="dwell_steps"):
        load_data_config(str(bad))
