"""Optical flow between consecutive camera frames.

``exact_flow`` is the simulator's ground truth: each pixel at t is lifted to 3-D with the depth buffer,
carried along with the rigid motion of the link it shows (from the segmentation mask and the link
poses at t and t+1) and projected again. ``farneback_flow`` is what a real camera would give.
Flow is in pixels, (dx right, dy down), defined on the pixels of the frame at t.
"""

from __future__ import annotations

import cv2
import numpy as np

from vtp.sim._pybullet import pb


def pose_matrix(position, quaternion) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = np.array(pb.getMatrixFromQuaternion(quaternion)).reshape(3, 3)
    m[:3, 3] = position
    return m


def segmentation_key(uid: int, link: int) -> int:
    """The value ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX writes for a pixel of (body, link)."""
    return uid + ((link + 1) << 24)


def scene_poses(client: int, robot_uid: int, robot_links: list[int], body_uids: list[int]) -> dict[int, np.ndarray]:
    """World pose of every rigid part the camera can see, keyed by its segmentation value."""
    poses = {}
    states = pb.getLinkStates(robot_uid, robot_links, computeForwardKinematics=1, physicsClientId=client)
    for link, state in zip(robot_links, states):
        poses[segmentation_key(robot_uid, link)] = pose_matrix(state[4], state[5])
    for uid in body_uids:
        poses[segmentation_key(uid, -1)] = pose_matrix(*pb.getBasePositionAndOrientation(uid, physicsClientId=client))
    return poses


def _pixel_grid(size: int) -> tuple[np.ndarray, np.ndarray]:
    v, u = np.mgrid[0:size, 0:size].astype(np.float64)
    return u, v


def exact_flow(depth: np.ndarray, seg: np.ndarray, poses_t: dict, poses_next: dict,
               view_proj: np.ndarray) -> np.ndarray:
    # A pixel of part k moves by VP · M_k · VP^-1 in homogeneous clip space, M_k = T_k(t+1) · T_k(t)^-1:
    # one 4x4 per visible part, no detour through world coordinates.
    size = depth.shape[0]
    u, v = _pixel_grid(size)
    ndc = np.stack([2 * (u + 0.5) / size - 1, 1 - 2 * (v + 0.5) / size, 2 * depth - 1, np.ones_like(u)], axis=-1)
    keys, part = np.unique(seg, return_inverse=True)
    inv_vp = np.linalg.inv(view_proj)
    moves = np.stack([
        view_proj @ poses_next[k] @ np.linalg.inv(poses_t[k]) @ inv_vp if k in poses_t else np.eye(4) for k in keys
    ])
    clip = np.einsum("pij,pj->pi", moves[part.reshape(-1)], ndc.reshape(-1, 4))
    ndc_next = clip[:, :2] / clip[:, 3:4]
    flow = np.stack([(ndc_next[:, 0] + 1) / 2 * size - 0.5 - u.reshape(-1),
                     (1 - ndc_next[:, 1]) / 2 * size - 0.5 - v.reshape(-1)], -1)
    return flow.reshape(size, size, 2).astype(np.float32)


def farneback_flow(rgb: np.ndarray, rgb_next: np.ndarray) -> np.ndarray:
    prev, nxt = (cv2.cvtColor(x, cv2.COLOR_RGB2GRAY) for x in (rgb, rgb_next))
    return cv2.calcOpticalFlowFarneback(prev, nxt, None, 0.5, 3, 9, 3, 5, 1.1, 0).astype(np.float32)


def warp_back(image_next: np.ndarray, flow: np.ndarray) -> np.ndarray:
    """Sample ``image_next`` at p + flow(p): with a right flow this reproduces the frame at t."""
    u, v = _pixel_grid(flow.shape[0])
    map_x, map_y = (u + flow[..., 0]).astype(np.float32), (v + flow[..., 1]).astype(np.float32)
    return cv2.remap(image_next, map_x, map_y, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

def forward_warp(image: np.ndarray, flow: np.ndarray) -> np.ndarray:
    """Approximately warp frame t [H, W, C] forward by the flow t->t+1 [H, W, 2] (pixels): frame t+1.

    Exact forward warping would splat each pixel p of frame t to p + flow(p). This samples frame t at
    q - flow(q) instead (cv2.remap with the negated flow, looked up at the target pixel q): the usual
    backward approximation, exact where the flow is locally constant, smeared at motion boundaries.
    (``warp_back`` is the opposite direction: frame t from frame t+1.)
    """
    v, u = np.mgrid[0: flow.shape[0], 0: flow.shape[1]].astype(np.float32)
    map_x, map_y = u - flow[..., 0].astype(np.float32), v - flow[..., 1].astype(np.float32)
    out = cv2.remap(np.ascontiguousarray(image, dtype=np.float32), map_x, map_y, interpolation=cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(image.shape)
