"""The world around the robot: physics settings, the ground, random movable boxes, a fixed camera."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vtp.sim._pybullet import pb
from vtp.sim.config import BoxConfig, CameraConfig, SimConfig

GROUND_COLOR = (0.78, 0.78, 0.74, 1.0)
BOX_COLORS = [(0.15, 0.45, 0.85, 1.0), (0.2, 0.7, 0.3, 1.0), (0.6, 0.3, 0.75, 1.0), (0.9, 0.8, 0.15, 1.0),
              (0.1, 0.7, 0.7, 1.0)]


@dataclass
class Box:
    uid: int
    half_extents: tuple[float, float, float]
    mass: float


def configure_physics(client: int, cfg: SimConfig) -> None:
    pb.resetSimulation(physicsClientId=client)
    pb.setGravity(0, 0, cfg.gravity, physicsClientId=client)
    pb.setPhysicsEngineParameter(
        fixedTimeStep=1.0 / cfg.physics_hz, numSolverIterations=cfg.solver_iterations,
        deterministicOverlappingPairs=1, physicsClientId=client,
    )


def add_ground(client: int) -> int:
    # a thin box rather than GEOM_PLANE: the tiny renderer draws it, and its top face is z = 0
    half = (3.0, 3.0, 0.01)
    col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=client)
    vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=GROUND_COLOR, physicsClientId=client)
    return pb.createMultiBody(0, col, vis, basePosition=(0, 0, -half[2]), physicsClientId=client)


def add_boxes(client: int, cfg: BoxConfig, q1_range: tuple[float, float], rng: np.random.Generator,
              keep_clear: tuple[float, float, float] | None = None) -> list[Box]:
    """Place a random number of boxes on the ground, inside the finger's reach and not overlapping.

    ``keep_clear`` (x, y, radius): a disc, the hanging finger at the arm's start, that no box may overlap
    (with ``cfg.finger_clearance`` to spare; a clearance of 0 turns the check off)."""
    boxes: list[Box] = []
    placed: list[tuple[float, float, float]] = []  # x, y, bounding radius
    if keep_clear is not None and cfg.finger_clearance > 0:
        placed.append((keep_clear[0], keep_clear[1], keep_clear[2] + cfg.finger_clearance - cfg.min_gap))
    count = int(rng.integers(cfg.count[0], cfg.count[1] + 1))
    for index in range(count):
        for _ in range(100):
            half = rng.uniform(cfg.half_extent[0], cfg.half_extent[1], size=3)
            radius = float(rng.uniform(*cfg.radius))
            angle = float(rng.uniform(*q1_range))
            x, y = radius * math.cos(angle), radius * math.sin(angle)
            bound = float(np.hypot(half[0], half[1]))
            if all(math.hypot(x - px, y - py) > bound + pr + cfg.min_gap for px, py, pr in placed):
                break
        else:
            continue  # no room left for this box
        placed.append((x, y, bound))
        mass = float(rng.uniform(*cfg.mass))
        yaw = float(rng.uniform(-math.pi, math.pi))
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half.tolist(), physicsClientId=client)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half.tolist(),
                                   rgbaColor=BOX_COLORS[index % len(BOX_COLORS)], physicsClientId=client)
        uid = pb.createMultiBody(
            mass, col, vis, basePosition=(x, y, half[2]), baseOrientation=pb.getQuaternionFromEuler((0, 0, yaw)),
            physicsClientId=client,
        )
        pb.changeDynamics(uid, -1, lateralFriction=cfg.lateral_friction, physicsClientId=client)
        boxes.append(Box(uid, tuple(float(h) for h in half), mass))
    return boxes


class Camera:
    """A fixed virtual camera; OpenGL conventions, matrices as row-major numpy arrays."""

    def __init__(self, cfg: CameraConfig):
        self.size = cfg.size
        self.view_gl = pb.computeViewMatrix(cfg.eye, cfg.target, cfg.up)
        self.proj_gl = pb.computeProjectionMatrixFOV(cfg.fov, 1.0, cfg.near, cfg.far)
        self.view = np.array(self.view_gl, dtype=np.float64).reshape(4, 4).T
        self.proj = np.array(self.proj_gl, dtype=np.float64).reshape(4, 4).T
        self.view_proj = self.proj @ self.view

    def render(self, client: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """RGB uint8 [H, W, 3], OpenGL depth buffer [H, W] in [0, 1], segmentation [H, W] (uid + (link+1) << 24)."""
        _, _, rgba, depth, seg = pb.getCameraImage(
            self.size, self.size, self.view_gl, self.proj_gl, renderer=pb.ER_TINY_RENDERER,
            flags=pb.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX, physicsClientId=client,
        )
        shape = (self.size, self.size)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(*shape, 4)[..., :3]
        return (rgb.copy(), np.asarray(depth, dtype=np.float64).reshape(shape),
                np.asarray(seg, dtype=np.int64).reshape(shape))

    def matrices(self) -> dict:
        return {"view": self.view.tolist(), "projection": self.proj.tolist(), "size": self.size,
                "convention": "OpenGL, row-major"}
