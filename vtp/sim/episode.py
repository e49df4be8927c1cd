"""One simulated episode: reset the scene, follow the random policy, log a transition every 100 steps."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vtp.core.schema import OBJECT_DISTANCE_CLIP, sample_key
from vtp.sim._pybullet import pb
from vtp.sim.config import SimConfig
from vtp.sim.flow import exact_flow, farneback_flow, scene_poses
from vtp.sim.oracle import oracle_state
from vtp.sim.policy import WaypointPolicy
from vtp.sim.robot import Robot, finger_hang
from vtp.sim.scene import Box, Camera, add_boxes, add_ground, configure_physics

# Which simulator wrote a dataset (dataset.json's simulator_revision): raised whenever a change of the code gives
# other bytes for the same config, so that `vtp data` never completes a folder with shards of two revisions.
# 1: vtp's first step and the first Dahl step; 2: Dahl's law driven by the two-step mean speed (vtp.sim.robot).
SIMULATOR_REVISION = 2


@dataclass
class Observation:
    proprio: np.ndarray  # [n_links + 3] float32: the finger's joints, then q1, q2, q3 (23 by default)
    force: np.ndarray  # [n_links] float32, mean over the interval before this observation
    object_force: np.ndarray  # [n_links] float32, the part of ``force`` that the boxes exert (ground = force - object)
    object_distance: np.ndarray  # [n_links] float32, each link's distance to the nearest box, clipped
    rgb: np.ndarray  # [size, size, 3] uint8, the camera's size (64 by default)
    depth: np.ndarray
    seg: np.ndarray
    poses: dict
    boxes: list  # per box: position and quaternion
    oracle: dict | None = None  # the oracle files at t (vtp.sim.oracle), where the simulation logs them


@dataclass
class PhysicsState:
    """A saved PyBullet state (pb.saveState) and the Python-side state the next step depends on, which
    saveState does not keep."""

    state: int
    friction: tuple  # Robot.friction_state()


def episode_rng(seed: int, episode: int) -> np.random.Generator:
    """Each episode's randomness depends on (seed, episode) alone, never on which worker runs it."""
    return np.random.default_rng(np.random.SeedSequence([seed, episode]))


class Simulation:
    """A PyBullet DIRECT client that runs episodes of the soft-finger scene, one after another.

    Args:
        cfg: the scene.
        oracle_state: add the oracle files (vtp.sim.oracle) to every sample; they only read the simulation, so
            the other files are the same bytes either way.
    """

    def __init__(self, cfg: SimConfig, oracle_state: bool = False):
        self.cfg, self.oracle_state = cfg, oracle_state
        self.client = pb.connect(pb.DIRECT)
        self.camera = Camera(cfg.camera)
        self.robot: Robot | None = None
        self.boxes: list[Box] = []

    def close(self) -> None:
        pb.disconnect(self.client)

    def reset(self, rng: np.random.Generator) -> None:
        """A fresh world each episode (resetSimulation), so an episode never depends on the one before."""
        configure_physics(self.client, self.cfg)
        self.ground = add_ground(self.client)
        self.robot = Robot(self.client, self.cfg.arm, self.cfg.finger, dt=1.0 / self.cfg.physics_hz)
        q1, _, q3 = self.cfg.arm.initial
        start = (q3 * np.cos(q1), q3 * np.sin(q1), self.cfg.finger.link_radius)  # the hanging finger's footprint
        self.boxes = add_boxes(self.client, self.cfg.boxes, self.cfg.arm.q1_range, rng, keep_clear=start)
        self.command = np.array(self.cfg.arm.initial, dtype=np.float64)

    def box_targets(self) -> list[tuple[float, float, float]]:
        """What the policy reaches for, per box now: its centre's x and y (m), and the q2 (m) at which the
        straight finger's tip meets its top."""
        hang, targets = finger_hang(self.cfg.finger), []
        for box in self.boxes:
            (x, y, z), _ = pb.getBasePositionAndOrientation(box.uid, physicsClientId=self.client)
            targets.append((x, y, z + box.half_extents[2] + hang))
        return targets

    def save(self) -> PhysicsState:
        """What the next step depends on, to rewind to: PyBullet's state and the joints' Dahl friction."""
        return PhysicsState(pb.saveState(physicsClientId=self.client), self.robot.friction_state())

    def restore(self, saved: PhysicsState) -> None:
        pb.restoreState(saved.state, physicsClientId=self.client)
        self.robot.restore_friction_state(saved.friction)

    def forget(self, saved: PhysicsState) -> None:
        pb.removeState(saved.state, physicsClientId=self.client)

    def step_forces(self, steps: int) -> tuple[np.ndarray, np.ndarray]:
        """Advance ``steps`` physics steps; return the per-link normal force averaged over them (N), in total
        and from the boxes alone. One getContactPoints per step, split by the partner body: the ground's
        share is the total minus the boxes'. Both sums add the same non-negative terms in the same order, so
        the object force never exceeds the total, bit for bit."""
        robot, client, ground, uid = self.robot, self.client, self.ground, self.robot.uid
        first = robot.finger_joints[0]
        force = [0.0] * self.cfg.finger.n_links  # plain floats: the same sums as numpy's, in the same order
        from_objects = [0.0] * self.cfg.finger.n_links
        springs, step, contacts = robot.apply_springs, pb.stepSimulation, pb.getContactPoints
        for _ in range(steps):
            springs()
            step(physicsClientId=client)
            for contact in contacts(bodyA=uid, physicsClientId=client):
                link, normal = contact[3] - first, contact[9]
                force[link] += normal
                if contact[2] != ground:
                    from_objects[link] += normal
        return (np.array(force) / steps).astype(np.float32), (np.array(from_objects) / steps).astype(np.float32)

    def step_interval(self, steps: int) -> np.ndarray:
        """Advance ``steps`` physics steps; return the per-link normal force averaged over them (N)."""
        return self.step_forces(steps)[0]

    def object_distance(self) -> np.ndarray:
        """Each finger link's distance (m) to the nearest box now, clipped to [0, OBJECT_DISTANCE_CLIP]:
        one getClosestPoints per box (it answers for every link), 0 where a link touches or penetrates."""
        robot, first, n = self.robot, self.robot.finger_joints[0], self.cfg.finger.n_links
        dist = np.full(n, OBJECT_DISTANCE_CLIP)
        for box in self.boxes:
            for point in pb.getClosestPoints(box.uid, robot.uid, OBJECT_DISTANCE_CLIP, physicsClientId=self.client):
                link = point[4] - first  # linkIndexB; the arm's links (below ``first``) are skipped
                if 0 <= link < n:
                    dist[link] = min(dist[link], point[8])
        return np.clip(dist, 0.0, OBJECT_DISTANCE_CLIP).astype(np.float32)

    def observe(self, forces: tuple[np.ndarray, np.ndarray]) -> Observation:
        rgb, depth, seg = self.camera.render(self.client)
        robot = self.robot
        links = list(range(pb.getNumJoints(robot.uid, physicsClientId=self.client)))
        poses = scene_poses(self.client, robot.uid, links, [self.ground] + [b.uid for b in self.boxes])
        boxes = [pb.getBasePositionAndOrientation(b.uid, physicsClientId=self.client) for b in self.boxes]
        oracle = oracle_state(self.client, robot, self.ground, self.boxes, self.cfg) if self.oracle_state else None
        return Observation(robot.proprio(), *forces, self.object_distance(), rgb, depth, seg, poses, boxes, oracle)

    def flow(self, obs: Observation, nxt: Observation) -> np.ndarray:
        if self.cfg.flow == "farneback":
            return farneback_flow(obs.rgb, nxt.rgb)
        return exact_flow(obs.depth, obs.seg, obs.poses, nxt.poses, self.camera.view_proj)

    def scene_meta(self) -> dict:
        """What every sample's meta.json says of the episode's scene: the boxes' sizes and masses, the camera."""
        return {"boxes": [{"half_extents": list(b.half_extents), "mass": b.mass} for b in self.boxes],
                "camera": self.camera.matrices()}

    def transition(self, obs: Observation, action: np.ndarray, nxt: Observation, episode: int, step: int, seed: int,
                   scene: dict, **meta) -> dict:
        """The sample (the schema's keys) of the transition from ``obs`` by ``action`` to ``nxt``; ``meta`` is
        added to its meta.json after the scene."""
        return {
            "__key__": sample_key(episode, step),
            "proprio.npy": obs.proprio,
            "force.npy": obs.force,
            "object_force.npy": obs.object_force,
            "object_distance.npy": obs.object_distance,
            "rgb.npy": obs.rgb,
            "action.npy": np.asarray(action, dtype=np.float32),
            "next_proprio.npy": nxt.proprio,
            "next_force.npy": nxt.force,
            "next_object_force.npy": nxt.object_force,
            "next_rgb.npy": nxt.rgb,
            "flow.npy": self.flow(obs, nxt).astype(np.float16),
            "meta.json": {
                "episode": episode, "step": step, "seed": seed,
                "box_poses": [{"position": list(p), "orientation": list(q)} for p, q in obs.boxes],
                **scene, **meta,
            },
            **(obs.oracle or {}),
        }

    def episode(self, seed: int, episode: int, steps: int, branch=None):
        """Yield ``steps`` transitions (dicts in the sample schema) of one episode.

        ``branch(t)``, where given, runs at each step once the arm holds its new command and before the
        interval's physics; whatever it simulates there it must rewind (vtp.sim.branching)."""
        rng = episode_rng(seed, episode)
        self.reset(rng)
        policy = WaypointPolicy(self.cfg.arm, self.cfg.policy, rng, targets=self.box_targets)
        interval, dt = self.cfg.substeps, 1.0 / self.cfg.log_hz
        settle = self.cfg.settle_steps
        self.step_forces(settle - interval)
        obs = self.observe(self.step_forces(interval))
        scene = self.scene_meta()
        for t in range(steps):
            action = policy(self.command)
            self.command = self.command + action
            self.robot.command(self.command, duration=dt)
            if branch is not None:
                branch(t)
            nxt = self.observe(self.step_forces(interval))
            yield self.transition(obs, action, nxt, episode, t, seed, scene)
            obs = nxt
