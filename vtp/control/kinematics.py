"""Where the finger's links are, from proprioception alone (the robot's forward kinematics), and how far a
link is from a box: what the touch task's cost reads off a predicted state. Batched torch, any leading dims.

The chain is vtp.sim.robot's: q1 turns the column about z, q2 lifts the carriage, q3 slides the arm out
along its x axis; the finger's first joint hangs ``FINGER_MOUNT`` below the arm's tip, each link is ``link_length``
long along its -z axis, and the joints alternate about y (even) and x (odd), base to tip.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from vtp.sim.config import FingerConfig
from vtp.sim.layout import ARM_JOINTS
from vtp.sim.robot import FINGER_MOUNT


def link_frames(proprio: Tensor, finger: FingerConfig, upto: int | None = None) -> tuple[Tensor, Tensor]:
    """Joint positions [..., L, 3] and link z axes [..., L, 3] (world) of links 0..upto (default: all)."""
    n = finger.n_links if upto is None else upto + 1
    q1, q2, q3 = proprio[..., ARM_JOINTS].unbind(-1)
    c1, s1 = torch.cos(q1), torch.sin(q1)
    zero, one = torch.zeros_like(q1), torch.ones_like(q1)
    # the rotation's columns: the frame's x, y and z axes in the world
    x, y, z = torch.stack([c1, s1, zero], -1), torch.stack([-s1, c1, zero], -1), torch.stack([zero, zero, one], -1)
    p = torch.stack([q3 * c1, q3 * s1, q2 - FINGER_MOUNT], -1)
    positions, axes = [], []
    for i in range(n):
        c, s = torch.cos(proprio[..., i:i + 1]), torch.sin(proprio[..., i:i + 1])
        if i % 2 == 0:  # about the frame's y axis
            x, z = c * x - s * z, s * x + c * z
        else:  # about its x axis
            y, z = c * y + s * z, -s * y + c * z
        positions.append(p)
        axes.append(z)
        p = p - finger.link_length * z
    return torch.stack(positions, -2), torch.stack(axes, -2)


def link_points(proprio: Tensor, finger: FingerConfig, link: int) -> Tensor:
    """[..., 3, 3]: three points along link ``link``'s capsule axis (its two cap centres and the middle)."""
    positions, axes = link_frames(proprio, finger, upto=link)
    p, z = positions[..., link, :], axes[..., link, :]
    r, length = finger.link_radius, finger.link_length
    along = torch.tensor([min(r, length / 2), length / 2, max(length - r, length / 2)], dtype=proprio.dtype)
    return p[..., None, :] - along[:, None] * z[..., None, :]


def tip_position(proprio: Tensor, finger: FingerConfig) -> Tensor:
    positions, axes = link_frames(proprio, finger)
    return positions[..., -1, :] - finger.link_length * axes[..., -1, :]


def quaternion_matrix(quat: np.ndarray) -> np.ndarray:
    """3x3 rotation of a (x, y, z, w) quaternion."""
    x, y, z, w = quat / np.linalg.norm(quat)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def box_distance(points: Tensor, centre: np.ndarray, quat: np.ndarray, half_extents) -> Tensor:
    """Signed distance (m) of points [..., 3] to a box's surface: negative inside."""
    rot = torch.as_tensor(quaternion_matrix(np.asarray(quat, dtype=np.float64)), dtype=points.dtype)
    local = (points - torch.as_tensor(centre, dtype=points.dtype)) @ rot  # R^T (p - c), row vectors
    q = local.abs() - torch.as_tensor(half_extents, dtype=points.dtype)
    return q.clamp_min(0).norm(dim=-1) + q.max(dim=-1).values.clamp_max(0)


def link_box_distance(proprio: Tensor, finger: FingerConfig, link: int, centre, quat, half_extents) -> Tensor:
    """[...]: the distance (m) from link ``link``'s capsule to the box, at least 0 (touching or inside)."""
    points = link_points(proprio, finger, link)
    return (box_distance(points, centre, quat, half_extents).min(dim=-1).values - finger.link_radius).clamp_min(0)
