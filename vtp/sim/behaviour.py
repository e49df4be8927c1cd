"""Three measurements of the finger's mechanics that pin its behaviour, whatever the step's implementation.

- ``ring_down``: the free finger (no boxes), bent (every third joint at 0.4 rad) and let go with the arm at
  its start pose; the time until every joint stays within ``RING_DOWN_BAND`` of straight.
- ``rest_shape``: the finger's shape at rest when gravity is tilted by ``REST_TILT`` (as if the arm's mount
  were tilted), ramped in over 2 s and held 2 s: the joint angles, base to tip.
- ``pressed_force``: the finger lowered beside a fixed box (no mass: it cannot move) and pushed 2 cm into its
  side by the arm: the normal force on each link, mean over the last 0.1 s.
- ``kick_decay``: the free finger's fastest (zig-zag) mode kicked, the joints' peak speed 2 s later: it must die
  out. An explicit friction law can feed that mode, whose velocity flips sign about every physics step, and
  keep it going for ever (Dahl's law driven by each step's own speed did: docs/results/physics_step).

tests/test_physics.py holds the values of the reference step (``reference_step``: velocity motors as joint
friction, springs sent from Python) and the tolerance the current step must keep; benchmarks/bench_sim.py
prints them for both.
"""

from __future__ import annotations

import copy
import math

import numpy as np

from vtp.sim._pybullet import pb
from vtp.sim.config import SimConfig
from vtp.sim.episode import Simulation
from vtp.sim.robot import finger_hang

RING_DOWN_BAND = 0.05  # rad
RING_DOWN_SECONDS = 15.0  # the longest ring-down measured
REST_TILT = math.radians(15)
PRESS_DEPTH = 0.02  # m, arm travel beyond first touch
KICK_SECONDS = 2.0


def reference_step(cfg: SimConfig) -> SimConfig:
    """A copy of ``cfg`` with the reference step (simulator revision 1's): joint friction 0.005 N m left to the
    velocity motors."""
    cfg = copy.deepcopy(cfg)
    cfg.finger.friction_model, cfg.finger.joint_friction = "motor", 0.005
    return cfg


def _scene(cfg: SimConfig) -> Simulation:
    cfg = copy.deepcopy(cfg)
    cfg.boxes.count = (0, 0)
    sim = Simulation(cfg)
    sim.reset(np.random.default_rng(0))
    return sim


def _hold(sim: Simulation, q, seconds: float, duration: float = 1.0) -> None:
    sim.robot.command(np.asarray(q, dtype=float), duration=duration)
    for _ in range(round(seconds * sim.cfg.log_hz)):
        sim.step_forces(sim.cfg.substeps)


def ring_down(cfg: SimConfig, band: float = RING_DOWN_BAND, seconds: float = RING_DOWN_SECONDS) -> dict:
    """{"seconds": the ring-down time (``seconds`` if it never settles), "amplitude": max |q| each 0.5 s}."""
    sim = _scene(cfg)
    try:
        for j in sim.robot.finger_joints[::3]:
            pb.resetJointState(sim.robot.uid, j, 0.4, physicsClientId=sim.client)
        sim.robot.command(np.array(cfg.arm.initial), duration=None)
        every = max(1, cfg.physics_hz // 100)  # look at the shape every 10 ms
        peak = []
        for _ in range(round(seconds * cfg.physics_hz / every)):
            sim.step_forces(every)
            peak.append(float(np.abs(sim.robot.finger_q()).max()))
        peak = np.array(peak)
        outside = np.nonzero(peak >= band)[0]
        last = outside[-1] + 1 if len(outside) else 0
        settled = seconds if len(outside) == len(peak) else last * every / cfg.physics_hz
        half = round(0.5 * cfg.physics_hz / every)
        return {"seconds": float(settled),
                "amplitude": [float(peak[i : i + half].max()) for i in range(0, len(peak), half)]}
    finally:
        sim.close()


def rest_shape(cfg: SimConfig, tilt: float = REST_TILT) -> np.ndarray:
    """The finger joint angles (rad, base to tip) at rest under gravity tilted by ``tilt`` toward +x."""
    sim = _scene(cfg)
    try:
        ramp = round(2 * cfg.log_hz)
        for i in range(1, ramp + 1):
            a = tilt * i / ramp
            pb.setGravity(-cfg.gravity * math.sin(a), 0, cfg.gravity * math.cos(a), physicsClientId=sim.client)
            sim.step_forces(cfg.substeps)
        _hold(sim, cfg.arm.initial, seconds=2.0)
        return sim.robot.finger_q()
    finally:
        sim.close()


def pressed_force(cfg: SimConfig, depth: float = PRESS_DEPTH) -> np.ndarray:
    """The normal force (N) on each link of the finger pushed ``depth`` into a fixed box's side."""
    sim = _scene(cfg)
    try:
        f = cfg.finger
        q1, _, q3 = cfg.arm.initial
        half = (0.05, 0.10, 0.05)  # the box's face toward the finger is x = q3 + radius + gap
        gap = 0.01
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=sim.client)
        pb.createMultiBody(0, col, -1, basePosition=(q3 + f.link_radius + gap + half[0], 0, half[2]),
                           physicsClientId=sim.client)
        finger = finger_hang(f)
        low = 2 * half[2] + finger - 0.06  # the last 6 cm of the finger beside the box
        _hold(sim, (q1, low, q3), seconds=1.5)
        _hold(sim, (q1, low, q3 + gap + depth), seconds=1.5)
        return sim.step_forces(cfg.substeps)[0]
    finally:
        sim.close()


def kick_decay(cfg: SimConfig, speed: float = 3.0, seconds: float = KICK_SECONDS) -> float:
    """The peak joint speed (rad/s) of the free finger over the last 0.25 s of ``seconds`` after its flexion
    and adduction joints were set moving at ``speed``, in alternating pairs (the chain's zig-zag mode)."""
    sim = _scene(cfg)
    try:
        robot = sim.robot
        for i, j in enumerate(robot.finger_joints):
            pb.resetJointState(robot.uid, j, 0.0, targetVelocity=speed * (-1) ** (i // 2), physicsClientId=sim.client)
        last = round(0.25 * cfg.physics_hz)
        sim.step_forces(round(seconds * cfg.physics_hz) - last)
        peak = 0.0
        for _ in range(last):
            sim.step_forces(1)
            states = pb.getJointStates(robot.uid, robot.finger_joints, physicsClientId=sim.client)
            peak = max(peak, max(abs(s[1]) for s in states))
        return float(peak)
    finally:
        sim.close()
