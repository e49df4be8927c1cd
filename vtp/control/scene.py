"""The data scene as a closed-loop plant: one episode of `vtp data`'s world, stepped by arm actions at 10 Hz.

The physics is vtp.sim's, called as `vtp data` calls it (``Simulation.reset`` with the episode's generator,
the settling steps, then per interval ``Robot.command`` over 0.1 s and ``Simulation.step_forces``); only the
actions differ: the controller's instead of the random waypoint policy's. The episode (seed, episode) is the
data scene's episode of that seed: the same boxes, sizes and masses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vtp.sim._pybullet import pb
from vtp.sim.config import SimConfig
from vtp.sim.episode import PhysicsState, Simulation, episode_rng
from vtp.sim.robot import finger_hang


@dataclass
class Reading:
    """What the robot senses after an interval (and the command it holds)."""

    # sizes of the scene's layout (SimConfig.layout), vtp control's the default finger's: vtp.sim.layout.FINGER
    proprio: np.ndarray  # [links + 3] float32: the finger's joints (rad), q1 (rad), q2, q3 (m)
    velocity: np.ndarray  # [links + 3] float32: proprio minus the previous reading (0 at the episode's start)
    force: np.ndarray  # [links] float32, N: each link's normal force, mean over the interval
    object_force: np.ndarray  # [links] float32, N: the boxes' part of it
    command: np.ndarray  # [3] float64: the commanded (q1, q2, q3)
    rgb: np.ndarray | None = None  # [size, size, 3] uint8 when the scene renders
    object_distance: np.ndarray | None = None  # [links] float32, m: each link's distance to the nearest box, clipped
    # as in the data (Simulation.object_distance), where the scene measures it (Scene(distances=True))


@dataclass
class Snapshot:
    """The simulation's saved state (Simulation.save) and the scene's own: its command and last reading."""

    physics: PhysicsState
    command: np.ndarray
    proprio: np.ndarray


class Scene:
    """``render``: each reading holds the camera image; ``distances``: each link's distance to the boxes (for the
    diagnostics: a distance head's predictions against the truth). A step with ``render=False`` (the
    privileged planner's rollouts) takes neither."""

    def __init__(self, cfg: SimConfig, render: bool = False, distances: bool = False):
        self.cfg, self.render, self.distances = cfg, render, distances
        self.sim = Simulation(cfg)
        arm = cfg.arm
        self.low = np.array([arm.q1_range[0], arm.q2_range[0], arm.q3_range[0]])
        self.high = np.array([arm.q1_range[1], arm.q2_range[1], arm.q3_range[1]])
        self.max_step = np.array(cfg.policy.max_step, dtype=np.float64)
        self.finger_length = finger_hang(cfg.finger)
        self.command = np.array(arm.initial, dtype=np.float64)
        self.layout = cfg.layout()  # the samples' sizes, as `vtp data` writes them for this scene
        self._proprio = np.zeros(len(self.layout.proprio), np.float32)

    def close(self) -> None:
        self.sim.close()

    @property
    def client(self) -> int:
        return self.sim.client

    @property
    def boxes(self):
        return self.sim.boxes

    def reset(self, seed: int, episode: int) -> Reading:
        """The data scene's episode (seed, episode), settled as `vtp data` settles it; the first reading."""
        self.sim.reset(episode_rng(seed, episode))
        interval = self.cfg.substeps
        self.sim.step_forces(self.cfg.settle_steps - interval)
        self.command = np.array(self.cfg.arm.initial, dtype=np.float64)
        self._proprio = self.sim.robot.proprio()
        return self._reading(self.sim.step_forces(interval), first=True)

    def place(self, arm_q: np.ndarray) -> Reading:
        """Move the arm to ``arm_q`` at once (the finger straight, Robot.reset), let it settle as at an
        episode's start, and give the first reading there."""
        interval = self.cfg.substeps
        self.command = np.array(arm_q, dtype=np.float64)
        self.sim.robot.reset(self.command)
        self.sim.step_forces(self.cfg.settle_steps - interval)
        self._proprio = self.sim.robot.proprio()
        return self._reading(self.sim.step_forces(interval), first=True)

    def clip(self, command: np.ndarray, action: np.ndarray) -> np.ndarray:
        """The action as executed: each axis within its largest step, the command within the workspace."""
        action = np.clip(np.asarray(action, dtype=np.float64), -self.max_step, self.max_step)
        return np.clip(command + action, self.low, self.high) - command

    def step(self, action: np.ndarray, render: bool | None = None) -> Reading:
        """Command (q1, q2, q3) + action (clipped as ``clip``), reached over one interval; the reading."""
        self.command = self.command + self.clip(self.command, action)
        self.sim.robot.command(self.command, duration=1.0 / self.cfg.log_hz)
        return self._reading(self.sim.step_forces(self.cfg.substeps), render=render)

    def _reading(self, forces, first: bool = False, render: bool | None = None) -> Reading:
        proprio = self.sim.robot.proprio()
        velocity = np.zeros_like(proprio) if first else proprio - self._proprio
        self._proprio = proprio
        rgb = self.sim.camera.render(self.client)[0] if (self.render if render is None else render) else None
        distance = self.sim.object_distance() if self.distances and render is not False else None
        return Reading(proprio, velocity, forces[0], forces[1], self.command.copy(), rgb, distance)

    # --- the privileged planner's model: the simulator itself, rewound after each candidate ---------------

    def save(self) -> Snapshot:
        return Snapshot(self.sim.save(), self.command.copy(), self._proprio.copy())

    def restore(self, snap: Snapshot) -> None:
        self.sim.restore(snap.physics)
        self.command, self._proprio = snap.command.copy(), snap.proprio.copy()

    def forget(self, snap: Snapshot) -> None:
        self.sim.forget(snap.physics)

    # --- geometry the tasks read ---------------------------------------------------------------------------

    def box_pose(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """Box ``index``'s centre (m) and orientation quaternion (x, y, z, w) now."""
        pos, quat = pb.getBasePositionAndOrientation(self.boxes[index].uid, physicsClientId=self.client)
        return np.array(pos), np.array(quat)

    def link_near_box(self, link: int, index: int, distance: float) -> bool:
        """Whether finger link ``link`` lies within ``distance`` (m) of box ``index`` now."""
        uid = self.sim.robot.uid
        points = pb.getClosestPoints(self.boxes[index].uid, uid, distance,
                                     linkIndexB=self.sim.robot.finger_joints[link], physicsClientId=self.client)
        return len(points) > 0
