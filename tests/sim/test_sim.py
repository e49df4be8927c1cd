"""The simulator itself: springs, contact forces, arm tracking, proprio order, flow."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from vtp.sim.config import SimConfig
from vtp.sim.episode import Simulation
from vtp.sim.flow import warp_back
from vtp.sim.robot import ARM_JOINTS

from conftest import one_box_scene


@pytest.fixture
def empty_scene():
    """The robot on the ground plane, no boxes."""
    cfg = SimConfig()
    cfg.boxes.count = (0, 0)
    sim = Simulation(cfg)
    sim.reset(np.random.default_rng(0))
    yield sim
    sim.close()


def hold(sim: Simulation, q, seconds: float) -> np.ndarray:
    sim.robot.command(np.asarray(q, dtype=float), duration=1.0)
    force = [sim.step_interval(sim.cfg.substeps) for _ in range(int(seconds * sim.cfg.log_hz))]
    return np.array(force)


def contacting_links(sim: Simulation) -> set[int]:
    first = sim.robot.finger_joints[0]
    return {c[3] - first for c in pb.getContactPoints(bodyA=sim.robot.uid, physicsClientId=sim.client)}


def test_free_finger_feels_no_force_and_returns_to_rest(empty_scene):
    sim = empty_scene
    for j in sim.robot.finger_joints[::3]:
        pb.resetJointState(sim.robot.uid, j, 0.4, physicsClientId=sim.client)
    force = hold(sim, sim.cfg.arm.initial, seconds=12)
    assert np.all(force == 0)
    assert np.abs(sim.robot.finger_q()).max() < 0.03


def test_finger_pressed_on_ground_feels_force_only_where_it_touches(empty_scene):
    sim = empty_scene
    q1, q2, q3 = sim.cfg.arm.initial
    tip_height = sim.robot.tip_position()[2]
    hold(sim, (q1, q2 - tip_height - 0.04, q3), seconds=1.5)  # tip 4 cm "below" the ground: it bends
    force = sim.step_interval(sim.cfg.substeps)
    touching = contacting_links(sim)
    assert touching and force.sum() > 0.1
    assert all(force[i] > 0 for i in touching)
    assert np.all(force[[i for i in range(20) if i not in touching]] == 0)
    assert np.abs(sim.robot.finger_q()).sum() > 0.3  # visibly bent


def test_finger_pushing_a_box_feels_it():
    sim, box, angle, touch, radius = one_box_scene()
    hold(sim, (angle, touch + 0.05, radius), seconds=2)  # above the box
    hold(sim, (angle, touch - 0.03, radius), seconds=1.5)  # press down onto it
    force = sim.step_interval(sim.cfg.substeps)
    box_contacts = pb.getContactPoints(bodyA=sim.robot.uid, bodyB=box.uid, physicsClientId=sim.client)
    assert box_contacts and force.sum() > 0.1
    touching = contacting_links(sim)
    assert np.all(force[[i for i in range(20) if i not in touching]] == 0)
    sim.close()


def test_arm_tracks_its_targets(empty_scene):
    sim = empty_scene
    target = np.array([0.5, 0.38, 0.5])
    hold(sim, target, seconds=1.5)
    assert np.allclose(sim.robot.arm_q(), target, atol=2e-3)


def test_proprio_order_is_finger_base_to_tip_then_q1_q2_q3(empty_scene):
    sim = empty_scene
    target = np.array([0.3, 0.4, 0.35])
    hold(sim, target, seconds=1.5)
    proprio = sim.robot.proprio()
    assert proprio.shape == (23,) and proprio.dtype == np.float32
    states = pb.getJointStates(sim.robot.uid, sim.robot.finger_joints + list(ARM_JOINTS), physicsClientId=sim.client)
    assert np.allclose(proprio, [s[0] for s in states], atol=1e-6)
    assert np.allclose(proprio[20:], target, atol=2e-3)


def test_exact_flow_warps_frame_onto_the_next_better_than_zero_flow():
    sim = Simulation(SimConfig())
    samples = list(sim.episode(seed=0, episode=0, steps=15))
    sim.close()
    warped_err, still_err = [], []
    for s in samples:
        flow = s["flow.npy"].astype(np.float32)
        moving = np.linalg.norm(flow, axis=-1) > 0.5
        if moving.sum() < 10:
            continue
        rgb, nxt = s["rgb.npy"].astype(float), s["next_rgb.npy"]
        warped_err.append(np.abs(warp_back(nxt, flow).astype(float) - rgb)[moving].mean())
        still_err.append(np.abs(nxt.astype(float) - rgb)[moving].mean())
    assert len(warped_err) >= 5
    assert np.mean(warped_err) < 0.7 * np.mean(still_err)


def test_episode_samples_follow_the_schema():
    from vtp.sim.layout import FINGER

    sim = Simulation(SimConfig())
    samples = list(sim.episode(seed=1, episode=7, steps=3))
    sim.close()
    assert [s["__key__"] for s in samples] == ["ep000007t0000", "ep000007t0001", "ep000007t0002"]
    for s in samples:
        for key, (dtype, shape) in FINGER.sample_keys().items():
            assert s[key].dtype == dtype and s[key].shape == shape, key
    # consecutive transitions chain: s_t+1 of one is s_t of the next
    assert np.array_equal(samples[0]["next_proprio.npy"], samples[1]["proprio.npy"])
    assert np.array_equal(samples[0]["next_rgb.npy"], samples[1]["rgb.npy"])
    # the action moves the arm's command; the arm follows it
    moved = samples[1]["proprio.npy"][20:] - samples[0]["proprio.npy"][20:]
    assert np.allclose(moved, samples[0]["action.npy"], atol=0.02)
