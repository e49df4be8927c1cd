"""Our simulated robot's layout: a cylindrical arm (q1, q2, q3) and a passive finger of ``n_links`` links.

The default scene's sizes are defined here and nowhere else: 20 finger joints, 3 arm joints, one force per
finger link, a 3-axis action and a 64x64 camera. Every other part of vtp reads the sizes from the dataset
(dataset.json's ``modalities``, vtp.core.layout) or from the checkpoint it loads.
"""

from __future__ import annotations

from vtp.core.layout import Channels, Layout, Mirror

N_FINGER_JOINTS = 20  # FingerConfig.n_links's default
N_ARM_JOINTS = 3  # q1 (rotary, about the vertical axis, rad), q2 (height, m), q3 (radial reach, m)
PROPRIO_DIM = N_FINGER_JOINTS + N_ARM_JOINTS
FORCE_DIM = N_FINGER_JOINTS
ACTION_DIM = N_ARM_JOINTS
IMAGE_SIZE = 64  # CameraConfig.size's default


def finger_layout(n_links: int = N_FINGER_JOINTS, image_size: int = IMAGE_SIZE) -> Layout:
    """The samples of our simulator with a finger of ``n_links`` links and a camera of ``image_size`` pixels.

    Proprio is the finger's joints base to tip (even ones flex about the link's y axis, odd ones about its x
    axis), then q1, q2, q3; the action is (dq1, dq2, dq3). In the mirror image across the x-z plane the odd
    finger joints and q1 change sign (vtp.data.mirror).

    Args:
        n_links: the finger's links (one joint and one contact sensor each).
        image_size: the camera image's side in pixels.

    Returns:
        The layout `vtp data` records for that scene.
    """
    finger = tuple(f"finger_q{i:02d}" for i in range(n_links))
    proprio = Channels(finger + ("q1", "q2", "q3"), ("rad",) * n_links + ("rad", "m", "m"))
    action = Channels(("dq1", "dq2", "dq3"), ("rad", "m", "m"))
    force = Channels(tuple(f"link{i:02d}" for i in range(n_links)), ("N",) * n_links)
    signs = [-1.0 if i % 2 else 1.0 for i in range(n_links)] + [-1.0, 1.0, 1.0]
    return Layout(proprio, action, force, image_size, flow=True, commanded=arm_channels(n_links),
                  mirror=Mirror(tuple(signs), (-1.0, 1.0, 1.0)), partner=True,
                  robot=f"simulated soft finger, {n_links} links")


def arm_channels(n_links: int) -> tuple[int, ...]:
    """The proprio channels of q1, q2 and q3 for a finger of ``n_links`` links: after the finger's."""
    return tuple(range(n_links, n_links + N_ARM_JOINTS))


FINGER = finger_layout()  # the default scene's

# the default scene's arm within proprio, for the simulator's own tools (vtp control's tasks and kinematics, which
# refuse other robots) and the privileged baseline's box features
ARM_JOINTS = slice(N_FINGER_JOINTS, PROPRIO_DIM)  # q1, q2, q3
Q1_INDEX = N_FINGER_JOINTS  # q1
