"""The simulator's oracle state at t: what the next step depends on and no reading shows.

`vtp data --oracle_state` writes it as extra files in each sample, beside the schema's own, for the error budget
of the next force (vtp.evaluation.error_budget): the boxes' poses and velocities, each finger joint's Dahl
friction state, and the contacts of each link with each partner. Every array has a fixed size (the most boxes
the scene's config allows), zeros where a box or a contact is absent, so that samples stack.

The files say the state at the last physics step before t (the instant the sample's ``proprio`` is read), not
a mean over the interval as ``force.npy`` is.
"""

from __future__ import annotations

import numpy as np

from vtp.sim._pybullet import pb
from vtp.sim.config import SimConfig

BOX_FIELDS = ("present", "x", "y", "z", "qx", "qy", "qz", "qw", "vx", "vy", "vz", "wx", "wy", "wz",
              "half_x", "half_y", "half_z", "mass")
BOX_UNITS = "1 (present), m, quaternion (x y z w), m/s, rad/s, m (half extents), kg"
FRICTION_ROWS = ("torque", "speed")
CONTACT_FIELDS = ("x", "y", "z", "normal_force")

BOXES_FILE = "oracle_boxes.npy"
FRICTION_FILE = "oracle_friction.npy"
CONTACTS_FILE = "oracle_contacts.npy"
ORACLE_FILES = (BOXES_FILE, FRICTION_FILE, CONTACTS_FILE)


def box_slots(cfg: SimConfig) -> int:
    """Rows of the box state: the most boxes an episode of ``cfg`` may hold."""
    return cfg.boxes.count[1]


def describe(cfg: SimConfig) -> dict:
    """What dataset.json says of the oracle files of ``cfg``'s samples: each file's dtype, shape, fields and
    units, and what it holds."""
    links, slots = cfg.finger.n_links, box_slots(cfg)
    return {
        "at": "the last physics step before t (where proprio is read); the samples' own files are unchanged",
        "files": {
            BOXES_FILE: {
                "dtype": "float32", "shape": [slots, len(BOX_FIELDS)], "fields": list(BOX_FIELDS), "units": BOX_UNITS,
                "holds": "every box of the scene, in the order meta.json lists them: present (1; 0 for an empty "
                         "row), position, orientation, linear and angular velocity of its centre (world frame), "
                         "half extents and mass; rows past the scene's boxes are zeros",
            },
            FRICTION_FILE: {
                "dtype": "float32", "shape": [len(FRICTION_ROWS), links], "fields": list(FRICTION_ROWS),
                "units": "N m (torque), rad/s (speed)",
                "holds": "each finger joint's Dahl friction state (vtp.sim.robot.Robot.friction_state): the friction "
                         "torque it carries, along its motion, and its speed at the last physics step, which the "
                         "next step's friction depends on; zeros where the friction model is not dahl",
            },
            CONTACTS_FILE: {
                "dtype": "float32", "shape": [links, 1 + slots, len(CONTACT_FIELDS)], "fields": list(CONTACT_FIELDS),
                "units": "m (position, world frame), N (normal force)",
                "holds": "per finger link (base to tip) and partner (0: the ground, 1 + i: box i of "
                         f"{BOXES_FILE}): the contact's position on the link (the force-weighted mean of its "
                         "points) and its normal force (their sum); zeros where the link does not touch the partner",
            },
        },
    }


def oracle_state(client: int, robot, ground: int, boxes: list, cfg: SimConfig) -> dict[str, np.ndarray]:
    """The oracle files of the sample at t, read from the simulation now (nothing is stepped or changed).

    Args:
        client: the PyBullet client.
        robot: the vtp.sim.robot.Robot.
        ground: the ground's body id.
        boxes: the scene's vtp.sim.scene.Box list, in creation order.
        cfg: the scene's config (the finger's link count, the most boxes).

    Returns:
        The file name -> array of each of ORACLE_FILES (``describe``'s shapes).
    """
    links, slots = cfg.finger.n_links, box_slots(cfg)
    state = np.zeros((slots, len(BOX_FIELDS)), dtype=np.float64)
    partner = {ground: 0}
    for i, box in enumerate(boxes[:slots]):
        position, orientation = pb.getBasePositionAndOrientation(box.uid, physicsClientId=client)
        linear, angular = pb.getBaseVelocity(box.uid, physicsClientId=client)
        state[i] = (1.0, *position, *orientation, *linear, *angular, *box.half_extents, box.mass)
        partner[box.uid] = 1 + i
    torque, speed = robot.friction_state()
    friction = np.array([torque, speed], dtype=np.float64)
    force = np.zeros((links, 1 + slots))
    weighted = np.zeros((links, 1 + slots, 3))
    plain = np.zeros((links, 1 + slots, 3))
    points = np.zeros((links, 1 + slots))
    first = robot.finger_joints[0]
    for contact in pb.getContactPoints(bodyA=robot.uid, physicsClientId=client):
        link, slot = contact[3] - first, partner.get(contact[2])
        if slot is None or not 0 <= link < links:
            continue
        normal, where = contact[9], np.asarray(contact[5])
        force[link, slot] += normal
        weighted[link, slot] += normal * where
        plain[link, slot] += where
        points[link, slot] += 1
    contacts = np.zeros((links, 1 + slots, len(CONTACT_FIELDS)))
    touching = points > 0
    pressed = touching & (force > 0)
    contacts[pressed, :3] = weighted[pressed] / force[pressed][:, None]
    resting = touching & ~pressed  # points without force: their plain mean
    contacts[resting, :3] = plain[resting] / points[resting][:, None]
    contacts[..., 3] = force
    return {BOXES_FILE: state.astype(np.float32), FRICTION_FILE: friction.astype(np.float32),
            CONTACTS_FILE: contacts.astype(np.float32)}
