"""The cylindrical arm and its passive finger of ``FingerConfig.n_links`` links, built directly as one PyBullet
multibody.

Link indices: 0 column (q1, revolute about z), 1 carriage (q2, prismatic along z), 2 radial arm
(q3, prismatic along the arm), 3..2 + n_links the finger links from base to tip (3..22 for the default 20).
Each link frame sits on its joint; finger joints alternate flexion/extension (about y) and adduction/abduction
(about x). The spring law is SoMo's (Graule et al., 2021): every physics step, torque = -k q (- d qdot) is sent
again with TORQUE_CONTROL, the default velocity motors being switched off. Joint friction joins the spring
torque as Dahl's friction model (``friction_model: dahl``), or is left to the velocity motors (``motor``:
a constraint per joint for the solver, several times the cost of a step: docs/results/physics_step).
"""

from __future__ import annotations

import numpy as np

from vtp.sim._pybullet import pb
from vtp.sim.config import ArmConfig, FingerConfig

ARM_JOINTS = (0, 1, 2)
FINGER_COLOR = (0.95, 0.45, 0.1, 1.0)
ARM_COLOR = (0.25, 0.27, 0.3, 1.0)
COLUMN_HEIGHT = 0.5
ARM_BAR_LENGTH = 0.6
FINGER_MOUNT = 0.02  # m from the arm's tip (q2's height) down to the first finger joint


def finger_hang(finger: FingerConfig) -> float:
    """How far (m) the straight finger's tip hangs below q2: the mount and every link."""
    return FINGER_MOUNT + finger.n_links * finger.link_length


class Robot:
    def __init__(self, client: int, arm: ArmConfig, finger: FingerConfig, dt: float = 1e-3):
        """``dt``: the physics time step (s), which Dahl's friction integrates over."""
        self.client, self.arm, self.finger, self.dt = client, arm, finger, dt
        self.finger_joints = list(range(3, 3 + finger.n_links))
        self.dahl = finger.friction_model == "dahl" and finger.joint_friction > 0
        self.friction = [0.0] * finger.n_links  # Dahl's friction torque of each joint (N m), along its motion
        self.previous_speed = [0.0] * finger.n_links  # each joint's speed at the step before (rad/s)
        self.uid = self._build()
        self._configure()

    def _shape(self, geom: int, color, offset=(0, 0, 0), **size) -> tuple[int, int]:
        col = pb.createCollisionShape(geom, collisionFramePosition=offset, physicsClientId=self.client, **size)
        vis_size = {("length" if k == "height" else k): v for k, v in size.items()}
        vis = pb.createVisualShape(geom, rgbaColor=color, visualFramePosition=offset, physicsClientId=self.client,
                                   **vis_size)
        return col, vis

    def _build(self) -> int:
        a, f = self.arm, self.finger
        column = self._shape(pb.GEOM_CYLINDER, ARM_COLOR, (0, 0, COLUMN_HEIGHT / 2), radius=0.03, height=COLUMN_HEIGHT)
        carriage = self._shape(pb.GEOM_BOX, ARM_COLOR, halfExtents=(0.04, 0.04, 0.03))
        # the bar slides radially: its tip (the link frame) is at q3, its body trails back toward the column
        bar = self._shape(pb.GEOM_BOX, ARM_COLOR, (-ARM_BAR_LENGTH / 2, 0, 0),
                          halfExtents=(ARM_BAR_LENGTH / 2, 0.015, 0.015))
        segment_height = max(f.link_length - 2 * f.link_radius, 1e-4)
        segment = self._shape(pb.GEOM_CAPSULE, FINGER_COLOR, (0, 0, -f.link_length / 2), radius=f.link_radius,
                              height=segment_height)

        shapes = [column, carriage, bar] + [segment] * f.n_links
        masses = [a.link_mass] * 3 + [f.link_mass] * f.n_links
        positions = ([(0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, -FINGER_MOUNT)]
                     + [(0, 0, -f.link_length)] * (f.n_links - 1))
        inertial = ([(0, 0, COLUMN_HEIGHT / 2), (0, 0, 0), (-ARM_BAR_LENGTH / 2, 0, 0)]
                    + [(0, 0, -f.link_length / 2)] * f.n_links)
        joint_types = [pb.JOINT_REVOLUTE, pb.JOINT_PRISMATIC, pb.JOINT_PRISMATIC] + [pb.JOINT_REVOLUTE] * f.n_links
        axes = [(0, 0, 1), (0, 0, 1), (1, 0, 0)] + [(0, 1, 0) if i % 2 == 0 else (1, 0, 0) for i in range(f.n_links)]
        n = len(shapes)
        return pb.createMultiBody(
            baseMass=0,
            baseCollisionShapeIndex=-1,
            baseVisualShapeIndex=-1,
            basePosition=(0, 0, 0),
            linkMasses=masses,
            linkCollisionShapeIndices=[s[0] for s in shapes],
            linkVisualShapeIndices=[s[1] for s in shapes],
            linkPositions=positions,
            linkOrientations=[(0, 0, 0, 1)] * n,
            linkInertialFramePositions=inertial,
            linkInertialFrameOrientations=[(0, 0, 0, 1)] * n,
            linkParentIndices=[0, 1, 2] + list(range(3, 3 + f.n_links)),
            linkJointTypes=joint_types,
            linkJointAxis=axes,
            physicsClientId=self.client,
        )

    def _configure(self) -> None:
        c, f = self.client, self.finger
        for link in ARM_JOINTS:  # the rigid arm is kinematic scenery: only the finger touches the world
            pb.setCollisionFilterGroupMask(self.uid, link, 0, 0, physicsClientId=c)
        for link in self.finger_joints:
            pb.changeDynamics(
                self.uid, link, lateralFriction=f.lateral_friction, angularDamping=f.angular_damping,
                jointLowerLimit=-f.joint_limit, jointUpperLimit=f.joint_limit, physicsClientId=c,
            )
        motor_force = f.joint_friction if f.friction_model == "motor" else 0.0  # 0: the motors are off
        pb.setJointMotorControlArray(
            self.uid, self.finger_joints, pb.VELOCITY_CONTROL, forces=[motor_force] * f.n_links, physicsClientId=c
        )
        self.reset(self.arm.initial)

    def reset(self, arm_q) -> None:
        for j, q in zip(ARM_JOINTS, arm_q):
            pb.resetJointState(self.uid, j, q, physicsClientId=self.client)
        for j in self.finger_joints:
            pb.resetJointState(self.uid, j, 0.0, physicsClientId=self.client)
        self.friction = [0.0] * self.finger.n_links
        self.previous_speed = [0.0] * self.finger.n_links
        self.command(arm_q, duration=None)

    def friction_state(self) -> tuple[list[float], list[float]]:
        """What the next step's friction depends on beside PyBullet's state (saveState keeps none of it): each
        joint's Dahl torque and its speed at the last step."""
        return list(self.friction), list(self.previous_speed)

    def restore_friction_state(self, state: tuple[list[float], list[float]]) -> None:
        self.friction, self.previous_speed = list(state[0]), list(state[1])

    def command(self, arm_q, duration: float | None) -> None:
        """Position targets for (q1, q2, q3), reached at constant speed over ``duration`` seconds."""
        current = self.arm_q()
        for j, target, force, q in zip(ARM_JOINTS, arm_q, self.arm.max_force, current):
            speed = {} if duration is None else {"maxVelocity": max(abs(target - q) / duration, 1e-4)}
            pb.setJointMotorControl2(
                self.uid, j, pb.POSITION_CONTROL, targetPosition=target, force=force,
                physicsClientId=self.client, **speed,
            )

    def apply_springs(self) -> None:
        """Send this step's joint torques: spring -k q, damping -d qdot and (``dahl``) the friction.

        One state read and one command per step, in plain Python: for a finger's tens of joints that is faster
        than numpy.
        Dahl's model (1968): the friction torque F of a joint follows its travel, dF = sigma (1 - F/f
        sign(qdot)) qdot dt, within the Coulomb limit f: a joint that slides feels f against its motion, one
        that reverses or sticks a stiff spring (sigma) that holds it short of f. Explicit, like the springs, with
        qdot the mean of this step's and the last one's: the chain's zig-zag mode, whose speed flips sign about
        every step, would otherwise find the friction a step late, pushing along its motion, and never die out.
        """
        f = self.finger
        states = pb.getJointStates(self.uid, self.finger_joints, physicsClientId=self.client)
        k, d = f.stiffness, f.damping
        if not self.dahl:
            torques = [-k * s[0] - d * s[1] for s in states]
        else:
            limit, gain, inverse = f.joint_friction, f.friction_stiffness * self.dt, 1.0 / f.joint_friction
            friction, previous, torques = self.friction, self.previous_speed, []
            for i, (q, qdot, _, _) in enumerate(states):
                value, speed = friction[i], 0.5 * (qdot + previous[i])
                previous[i] = qdot
                value += gain * speed * (1.0 - value * inverse) if speed > 0 else gain * speed * (1.0 + value * inverse)
                value = limit if value > limit else (-limit if value < -limit else value)
                friction[i] = value
                torques.append(-k * q - d * qdot - value)
        pb.setJointMotorControlArray(self.uid, self.finger_joints, pb.TORQUE_CONTROL, forces=torques,
                                     physicsClientId=self.client)

    def finger_q(self) -> np.ndarray:
        return np.array([s[0] for s in pb.getJointStates(self.uid, self.finger_joints, physicsClientId=self.client)])

    def arm_q(self) -> np.ndarray:
        return np.array([s[0] for s in pb.getJointStates(self.uid, ARM_JOINTS, physicsClientId=self.client)])

    def proprio(self) -> np.ndarray:
        """The n_links finger joint angles (base to tip), then q1, q2, q3 (vtp.sim.layout.finger_layout)."""
        states = pb.getJointStates(self.uid, self.finger_joints + list(ARM_JOINTS), physicsClientId=self.client)
        return np.array([s[0] for s in states], dtype=np.float32)

    def tip_position(self) -> np.ndarray:
        last = self.finger_joints[-1]
        frame = pb.getLinkState(self.uid, last, computeForwardKinematics=True, physicsClientId=self.client)
        rot = np.array(pb.getMatrixFromQuaternion(frame[5])).reshape(3, 3)
        return np.array(frame[4]) + rot @ np.array([0, 0, -self.finger.link_length])
