"""The simulator for a finger of another link count and a camera of another size: configs/data/finger12.yaml's."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from vtp.data.config import load_data_config
from vtp.sim.config import SimConfig
from vtp.sim.episode import Simulation
from vtp.sim.layout import FINGER, finger_layout
from vtp.sim.robot import finger_hang

from conftest import CONF, REPO

FINGER12 = REPO / "configs" / "data" / "finger12.yaml"
TINY12 = CONF / "data_tiny_finger12.yaml"


def test_the_finger12_configs_are_one_robot_of_the_default_length():
    full, tiny = load_data_config(FINGER12).sim, load_data_config(TINY12).sim
    assert full.layout() == tiny.layout() == finger_layout(12, 96)
    assert full.layout().differences(FINGER)  # another robot than the default's
    assert finger_hang(full.finger) == pytest.approx(finger_hang(SimConfig().finger))
    # the rest of the scene is data/default's: the same arm, boxes, walk and physics
    default = SimConfig()
    for part in ("arm", "boxes", "policy"):
        assert getattr(full, part) == getattr(default, part), part
    timing = (default.physics_hz, default.log_hz, default.settle_steps)
    assert (full.physics_hz, full.log_hz, full.settle_steps) == timing


def test_a_12_link_finger_writes_the_samples_of_its_layout():
    cfg = load_data_config(TINY12).sim
    sim = Simulation(cfg)
    try:
        samples = list(sim.episode(seed=1, episode=7, steps=3))
        robot = sim.robot
        assert len(robot.finger_joints) == 12 == pb.getNumJoints(robot.uid, physicsClientId=sim.client) - 3
    finally:
        sim.close()
    for s in samples:
        for key, (dtype, shape) in cfg.layout().sample_keys().items():
            assert s[key].dtype == dtype and s[key].shape == shape, key
    assert np.array_equal(samples[0]["next_proprio.npy"], samples[1]["proprio.npy"])
    moved = samples[1]["proprio.npy"][12:] - samples[0]["proprio.npy"][12:]  # q1, q2, q3 after the finger's
    assert np.allclose(moved, samples[0]["action.npy"], atol=0.02)
    assert samples[0]["meta.json"]["camera"]["size"] == 96


def test_the_12_link_finger_hangs_straight_to_its_length_and_bends_on_a_box():
    cfg = load_data_config(TINY12).sim
    cfg.boxes.count = (1, 1)
    sim = Simulation(cfg)
    try:
        sim.reset(np.random.default_rng(3))
        sim.step_forces(cfg.settle_steps)
        q1, q2, _ = sim.robot.arm_q()
        assert np.abs(sim.robot.finger_q()).max() < 1e-3  # hangs straight
        assert sim.robot.tip_position()[2] == pytest.approx(q2 - finger_hang(cfg.finger), abs=1e-3)
        box = sim.boxes[0]
        (x, y, _), _ = pb.getBasePositionAndOrientation(box.uid, physicsClientId=sim.client)
        touch = 2 * box.half_extents[2] + finger_hang(cfg.finger)  # q2 at which the straight tip meets its top
        assert cfg.arm.q2_range[0] < touch - 0.03  # the workspace lets it press onto the box
        command = np.array([np.arctan2(y, x), touch + 0.05, np.hypot(x, y)])
        for height in (touch + 0.05, touch - 0.03):  # above the box, then pressed onto it
            command[1] = height
            sim.robot.command(command, duration=1.0)
            for _ in range(15):
                force, from_box = sim.step_forces(cfg.substeps)
        assert from_box.sum() > 0.1 and np.array_equal(force, from_box)  # the box, not the ground
        assert np.abs(sim.robot.finger_q()).sum() > 0.1  # bent
    finally:
        sim.close()


@pytest.mark.parametrize("size", [8, 40, 65])
def test_a_camera_must_be_a_multiple_of_16_pixels(size):
    cfg = SimConfig()
    cfg.camera.size = size
    assert any(name == "size" for name, _ in cfg.camera.check())
