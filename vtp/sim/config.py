"""Every physical parameter of the simulated robot and scene, with documented defaults.

Lengths in m, masses in kg, angles in rad, stiffness in N·m/rad, time in s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from vtp.core.layout import Layout
from vtp.sim.layout import IMAGE_SIZE, N_FINGER_JOINTS, finger_layout

# The most a scene may ask for, far beyond the configs of configs/data: each costs simulation time (or, the
# camera, memory) in proportion, without end where a value had no bound.
MAX_LINKS = 100  # finger links, each a body of the chain PyBullet solves every physics step
MAX_BOXES = 50  # boxes per episode, each placed in up to 100 tries
MAX_CAMERA_SIZE = 256  # pixels a side: a sample holds two frames and the flow (0.7 MB at 256)
MAX_PHYSICS_HZ = 100_000  # physics steps per second of robot time
MAX_SETTLE_STEPS = 100_000  # physics steps before an episode's first sample
MAX_SOLVER_ITERATIONS = 1000  # the constraint solver's iterations per physics step


@dataclass
class FingerConfig:
    """The passive soft finger: a chain of rigid capsule links joined by spring joints, hanging from the arm."""

    # links of the finger, base to tip: one joint and one contact sensor each
    n_links: int = N_FINGER_JOINTS
    link_length: float = 0.015  # the default 20 links -> a 0.30 m finger (configs/data/finger12.yaml: 12 x 0.025)
    # radius of each link's capsule
    link_radius: float = 0.008
    link_mass: float = 0.02  # every link the same mass
    stiffness: float = 0.5  # every joint the same spring: torque = -k q (SoMo's law)
    # viscous term -d qdot sent with the spring. It is explicit (as PyBullet's own jointDamping is): the chain's
    # fastest (zig-zag) mode blows up once dt times the largest eigenvalue of M^-1 d reaches 2, which at 1 kHz
    # is d = 1.5e-3 (1e-3: 1.33). So more damping cannot replace the joint friction below.
    damping: float = 1e-3
    angular_damping: float = 0.04  # PyBullet's per-link velocity damping (its default)
    # Coulomb joint friction (N m): a little is what lets the swinging finger come to rest in seconds; 0 turns
    # it off (SoMo). ``friction_model`` says how it is applied:
    # - "dahl": with the spring torques, as Dahl's friction model (a torque that follows the joint's travel,
    #   dF = friction_stiffness (1 - F/f sign(qdot)) dq, |F| <= f): no work for the constraint solver. 0.006
    #   gives the ring-down, rest shape and pressed force of the motors' 0.005 (tests/test_physics.py);
    # - "motor": as the limit force of PyBullet's velocity motors (with 0.005, simulator revision 1's step): a
    #   row per joint more for the constraint solver, several times the cost of a step (docs/results/physics_step).
    joint_friction: float = 0.006
    # how joint_friction is applied: "dahl" or "motor" (see joint_friction)
    friction_model: Literal["dahl", "motor"] = "dahl"
    # N m/rad, Dahl's pre-sliding stiffness: sliding sets in after about joint_friction / friction_stiffness
    # of travel. Explicit, like the spring; its law is driven by the joint's speed averaged over two physics
    # steps, which the chain's fastest (zig-zag) mode, flipping sign about every step, averages away (driven by
    # each step's own speed, the law fed a kicked zig-zag mode: vtp.sim.behaviour.kick_decay,
    # docs/results/physics_step).
    friction_stiffness: float = 0.5
    joint_limit: float = 1.2  # |q| bound of each finger joint
    # the links' Coulomb friction coefficient against the boxes and the ground
    lateral_friction: float = 0.8

    def check(self):
        if not 2 <= self.n_links <= MAX_LINKS:
            yield "n_links", f"a finger needs 2 links or more, at most {MAX_LINKS}; got {self.n_links}"
        for name in ("link_length", "link_radius", "link_mass", "stiffness"):
            if getattr(self, name) <= 0:
                yield name, "must be positive"
        for name in ("damping", "joint_friction", "angular_damping"):
            if getattr(self, name) < 0:
                yield name, "must be non-negative"
        if self.friction_stiffness <= 0:
            yield "friction_stiffness", "must be positive"


@dataclass
class ArmConfig:
    """The cylindrical workspace: q1 about the vertical axis, q2 height of the arm, q3 radial reach.

    The straight finger's tip hangs vtp.sim.robot.finger_hang below the arm: the 0.02 m mount and every link,
    0.32 m for the default finger (20 x 0.015 m links) and for configs/data/finger12.yaml's (12 x 0.025 m), so
    its tip is at z = q2 - 0.32 when straight. With that finger the default q2_range (0.30, 0.46) puts the tip
    between 2 cm "below" the ground (a graze: the finger bends over) and 14 cm above it, i.e. level with the
    tops of the boxes (8-16 cm): the boxes, not the ground, take most of the force.
    configs/data/ground_heavy.yaml sets (0.26, 0.46), whose tip reaches 6 cm "below" the ground. A finger of
    another length needs a q2_range shifted by the difference.
    """

    # rad, the arm's rotation about the vertical axis: the workspace's angle (low, high)
    q1_range: tuple[float, float] = (-math.pi / 3, math.pi / 3)
    # m, the arm's height: where the finger hangs from (low, high)
    q2_range: tuple[float, float] = (0.30, 0.46)
    # m, the arm's radial reach from the column (low, high)
    q3_range: tuple[float, float] = (0.28, 0.56)
    initial: tuple[float, float, float] = (0.0, 0.46, 0.42)  # the predetermined start configuration
    max_force: tuple[float, float, float] = (200.0, 500.0, 500.0)  # position-control motor limits
    # each of the arm's three links (column, carriage, bar)
    link_mass: float = 1.0

    def check(self):
        for name in ("q1_range", "q2_range", "q3_range"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                yield name, f"needs low < high, got {lo} >= {hi}"
        for i, name in enumerate(("q1_range", "q2_range", "q3_range")):
            lo, hi = getattr(self, name)
            if not lo <= self.initial[i] <= hi:
                yield "initial", f"value {self.initial[i]} lies outside {name} {lo, hi}"
        if self.q3_range[0] <= 0.08:
            yield "q3_range", "the finger must hang clear of the arm's column (> 0.08 m)"


@dataclass
class BoxConfig:
    """Movable boxes (dynamic, with mass) on the ground, placed at random in the arm's sweep.

    Each box's three half extents are drawn from ``half_extent``; its centre from the ring ``radius`` (the
    q3 range) and the q1 range, with bounding circles ``min_gap`` apart and clear of the finger's start.
    Defaults: 5-7 boxes of 8-16 cm sides, covering about a third of the swept sector, so that the finger
    mostly meets boxes (configs/data/ground_heavy.yaml: 3-5 boxes of 7-14 cm).
    """

    count: tuple[int, int] = (5, 7)  # min, max boxes per episode
    # m, the range each of a box's three half sides is drawn from (low, high)
    half_extent: tuple[float, float] = (0.04, 0.08)
    # kg, the range each box's mass is drawn from (low, high)
    mass: tuple[float, float] = (0.05, 0.3)
    # the boxes' Coulomb friction coefficient, against the ground and the finger
    lateral_friction: float = 0.6
    radius: tuple[float, float] = (0.28, 0.56)  # placement ring, inside the reach of the finger
    min_gap: float = 0.02  # between boxes
    # free space (m) between any box and the finger hanging at the arm's start pose, so that no episode starts
    # with the finger inside a box; 0 turns the check off (configs/data/ground_heavy.yaml does)
    finger_clearance: float = 0.02

    def check(self):
        for name in ("count", "half_extent", "mass", "radius"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                yield name, f"needs 0 <= low <= high, got {lo, hi}"
        if self.count[1] > MAX_BOXES:
            yield "count", f"at most {MAX_BOXES} boxes, got {self.count[1]}"
        if self.half_extent[0] <= 0:
            yield "half_extent", "must be positive"
        if self.finger_clearance < 0:
            yield "finger_clearance", "must be non-negative"


@dataclass
class CameraConfig:
    """The fixed RGB camera that watches the finger and the boxes (a pinhole camera, square image)."""

    # m, where the camera is (x, y, z)
    eye: tuple[float, float, float] = (1.05, 0.0, 0.62)
    # m, the point the camera looks at
    target: tuple[float, float, float] = (0.38, 0.0, 0.12)
    # the direction that is up in the image
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    fov: float = 62.0  # degrees, vertical
    # m, the near clipping plane: nothing closer to the camera is drawn
    near: float = 0.05
    # m, the far clipping plane: nothing farther from the camera is drawn
    far: float = 4.0
    # pixels a side of the square RGB image (and of the flow)
    size: int = IMAGE_SIZE

    def check(self):
        if self.size < 16 or self.size % 16:
            yield "size", "must be a multiple of 16 pixels, 16 or more (the image encoder halves it four times)"
        elif self.size > MAX_CAMERA_SIZE:
            yield "size", f"at most {MAX_CAMERA_SIZE} pixels, got {self.size}"
        if not 0 < self.near < self.far:
            yield "near", "needs 0 < near < far"
        if not 0 < self.fov < 180:
            yield "fov", "must lie in (0, 180) degrees"


@dataclass
class PolicyConfig:
    """Random waypoints over the cylindrical workspace, followed at a bounded speed.

    Each interval the arm moves by at most ``max_step`` toward the current waypoint (plus noise);
    a new uniform waypoint is drawn when the current one is reached or after ``patience`` intervals.
    With probability ``hold_prob`` an interval is a null action (the arm holds still).
    A share ``low_bias`` of the waypoints has its height drawn in the lower half of q2, and a share
    ``object_bias`` is drawn over a box: q1 and q3 put the finger above that box's current centre (within
    ``object_jitter``), so that the finger reaches for boxes, presses on them and pushes them. Defaults:
    0.6 and 0.7 (configs/data/ground_heavy.yaml: 0.5 and 0, uniform over the workspace).
    A share ``press_prob`` of the box waypoints takes, instead of the drawn height, the one that commands the
    straight finger's tip ``press_depth`` (m) below the box's top: the tip pressed onto the box. A share
    ``dwell_prob`` of the waypoints, once reached, is held for a number of intervals drawn from
    ``dwell_steps`` (inclusive): the arm stands still where it reached, a press held, which the plain walk
    never holds for more than a few steps. Both are off by default and then draw nothing, so that the data
    of a config without them stay as they were (configs/data/control.yaml turns them on).
    """

    max_step: tuple[float, float, float] = (0.12, 0.03, 0.03)  # rad, m, m per 0.1 s
    # rad, m, m: the standard deviation of the Gaussian noise on each step
    noise: tuple[float, float, float] = (0.02, 0.005, 0.005)
    # intervals after which a waypoint not yet reached is replaced by a new one
    patience: int = 25
    # probability that an interval is a null action (the arm holds still)
    hold_prob: float = 0.05
    low_bias: float = 0.6  # share of waypoints drawn in the lower half of q2: more contact
    object_bias: float = 0.7  # share of waypoints drawn over a box (its current centre, q1 and q3)
    object_jitter: float = 0.03  # m, uniform offset of such a waypoint from the box centre, in x and in y
    press_prob: float = 0.0  # share of the box waypoints whose height presses the tip onto the box's top
    press_depth: tuple[float, float] = (0.0, 0.03)  # m the tip is commanded below the top, drawn uniformly
    dwell_prob: float = 0.0  # share of waypoints held still once reached
    dwell_steps: tuple[int, int] = (5, 20)  # intervals such a waypoint is held, drawn uniformly (inclusive)

    def check(self):
        if any(s <= 0 for s in self.max_step):
            yield "max_step", "must be positive"
        if not 0 <= self.hold_prob <= 1:
            yield "hold_prob", "is a probability"
        if not 0 <= self.low_bias <= 1:
            yield "low_bias", "is a probability"
        if not 0 <= self.object_bias <= 1:
            yield "object_bias", "is a probability"
        if self.object_jitter < 0:
            yield "object_jitter", "must be non-negative"
        if not 0 <= self.press_prob <= 1:
            yield "press_prob", "is a probability"
        if not self.press_depth[0] <= self.press_depth[1]:
            yield "press_depth", "needs low <= high"
        if not 0 <= self.dwell_prob <= 1:
            yield "dwell_prob", "is a probability"
        if not 1 <= self.dwell_steps[0] <= self.dwell_steps[1]:
            yield "dwell_steps", "needs 1 <= low <= high"


@dataclass
class SimConfig:
    """The simulated scene: the physics' rates, the finger, the arm, the boxes, the camera and the motion."""

    # physics steps per second of robot time (PyBullet's fixed time step is 1 / physics_hz)
    physics_hz: int = 1000
    # samples (and actions) per second: the control rate; physics_hz is a multiple of it
    log_hz: int = 10
    settle_steps: int = 300  # physics steps before the first logged sample
    # m/s², along z
    gravity: float = -9.81
    # PyBullet's constraint-solver iterations per physics step
    solver_iterations: int = 50
    # the optical flow stored with each sample: "exact", the simulator's ground truth from depth and
    # the link poses (vtp.sim.flow); "farneback", OpenCV's estimate from the two frames, as a real camera gives
    flow: Literal["exact", "farneback"] = "exact"
    finger: FingerConfig = field(default_factory=FingerConfig)
    arm: ArmConfig = field(default_factory=ArmConfig)
    boxes: BoxConfig = field(default_factory=BoxConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)

    @property
    def substeps(self) -> int:
        return self.physics_hz // self.log_hz

    def layout(self) -> Layout:
        """What this scene's samples hold (vtp.core.layout): the finger's links, the camera's size."""
        return finger_layout(self.finger.n_links, self.camera.size)

    def check(self):
        if self.physics_hz <= 0 or self.log_hz <= 0 or self.physics_hz % self.log_hz:
            yield "physics_hz", f"must be a positive multiple of log_hz ({self.log_hz})"
        elif self.physics_hz > MAX_PHYSICS_HZ:
            yield "physics_hz", f"at most {MAX_PHYSICS_HZ}, got {self.physics_hz}"
        elif not self.substeps <= self.settle_steps <= MAX_SETTLE_STEPS:
            yield "settle_steps", (f"must cover one logging interval ({self.substeps} steps), "
                                   f"at most {MAX_SETTLE_STEPS}; "
                                   f"got {self.settle_steps}")
        if not 1 <= self.solver_iterations <= MAX_SOLVER_ITERATIONS:
            yield "solver_iterations", f"must lie in 1..{MAX_SOLVER_ITERATIONS}, got {self.solver_iterations}"
