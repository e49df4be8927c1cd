"""The scene's mirror symmetry: the reflection y -> -y across the world's x-z plane.

That plane holds the arm's column, the arm at q1 = 0, the camera's eye, target and up vector; the boxes'
azimuths and yaws, the policy's waypoints and its noise are drawn from ranges symmetric about it. So the
mirror image of an episode is an episode of the same scene, as likely as the episode itself, and every
training transition has a twin a model can learn from at no cost of simulation (`mirror` in
PerceptionModule, `vtp baselines --mirror`).

What the reflection does to each reading (vtp/sim/robot.py's joint axes):
- q1, about z: negated. q2 (along z) and q3 (along the radial arm, in the plane at q1 = 0): unchanged.
- finger joints: flexion/extension, about the link's y axis (even joints), unchanged; adduction/abduction,
  about its x axis (odd joints), negated. A rotation about an axis in the plane of reflection changes sign; one
  about the plane's normal does not.
- the action, a change of (q1, q2, q3): as the arm's joints.
- normal forces and distances to the boxes: unchanged, link by link.
- the camera image and the optical flow: flipped left to right (the image's columns run along y), and the flow's
  horizontal component negated.
- a box at (x, y, z) with quaternion (qx, qy, qz, qw): at (x, -y, z) with (-qx, qy, -qz, qw).

`tests/test_mirror.py` checks it in the simulator: a mirrored scene driven by mirrored actions gives the
mirrored readings. Up to the contact solver's order of operations, which is not symmetric: free motion matches
to 1e-6 rad, a contact's force drifts by a few percent over a few steps, as two runs of a chaotic contact do.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping

import numpy as np

from vtp.core.config import ConfigError
from vtp.core.schema import ACTION_DIM, N_FINGER_JOINTS, PROPRIO_DIM

PROPRIO_SIGNS = np.ones(PROPRIO_DIM, dtype=np.float32)
PROPRIO_SIGNS[1:N_FINGER_JOINTS:2] = -1.0  # adduction/abduction, about x
PROPRIO_SIGNS[N_FINGER_JOINTS] = -1.0  # q1
ACTION_SIGNS = np.ones(ACTION_DIM, dtype=np.float32)
ACTION_SIGNS[0] = -1.0  # dq1
FLOW_SIGNS = np.array([-1.0, 1.0], dtype=np.float32)  # (dx, dy) in pixels: dx along the image's columns

# batch key -> channel signs (vectors) ; images flip their columns too. Keys in UNCHANGED stay as they are.
SIGNED = {"proprio": PROPRIO_SIGNS, "next_proprio": PROPRIO_SIGNS, "velocity": PROPRIO_SIGNS, "action": ACTION_SIGNS}
FLIPPED = {"vision": None, "next_vision": None, "flow": FLOW_SIGNS}  # image key -> channel signs (None: all +1)
UNCHANGED = frozenset({"force", "next_force", "object_force", "next_object_force", "object_distance", "next_object_distance",
                       "episode", "step"})


def check_keys(keys) -> None:
    """Refuse a key the reflection has no rule for: a silently unmirrored reading would be a wrong sample."""
    if unknown := sorted(set(keys) - set(SIGNED) - set(FLIPPED) - UNCHANGED):
        raise KeyError(f"the mirror augmentation has no rule for batch keys {unknown} (vtp/data/mirror.py)")


def mirror_arrays(sample: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """One sample (or a batch, leading dims) in physical units and the stored layout (images [..., H, W, C]),
    reflected."""
    check_keys(sample)
    out = {}
    for key, x in sample.items():
        if key in SIGNED:
            x = x * SIGNED[key]
        elif key in FLIPPED:
            x = x[..., ::-1, :]
            if FLIPPED[key] is not None:
                x = x * FLIPPED[key]
        out[key] = np.ascontiguousarray(x).astype(np.asarray(sample[key]).dtype, copy=False)
    return out


def mirror_pose(position, orientation) -> tuple[list[float], list[float]]:
    """A body's pose (position, xyzw quaternion) reflected across the x-z plane."""
    (x, y, z), (qx, qy, qz, qw) = position, orientation
    return [x, -y, z], [-qx, qy, -qz, qw]


def require_symmetric(manifest: Mapping, root, what: str, hint: str = "", key: str | None = None) -> None:
    """Refuse ``what`` (an option that needs the reflection) for a dataset whose scene breaks it: a ConfigError
    naming the data folder and each problem its dataset.json shows."""
    if problems := list(symmetry_problems(manifest.get("config", {}).get("sim", {}))):
        raise ConfigError(f"{root}: {what} needs a scene that is mirror-symmetric across the x-z plane "
                          f"(vtp/data/mirror.py), and its dataset.json says: {'; '.join(problems)}" + hint, key=key)


def symmetry_problems(sim: Mapping) -> Iterator[str]:
    """What in a scene (dataset.json's config.sim) breaks the reflection, one line each; nothing for the
    default scene."""
    arm, camera = sim.get("arm", {}), sim.get("camera", {})
    low, high = arm.get("q1_range", (0.0, 0.0))
    if not math.isclose(low, -high, abs_tol=1e-9):
        yield f"arm.q1_range {[low, high]} is not symmetric about 0 (boxes and waypoints are drawn from it)"
    if arm.get("initial") and not math.isclose(arm["initial"][0], 0.0, abs_tol=1e-9):
        yield f"arm.initial's q1 is {arm['initial'][0]}, not 0"
    for name in ("eye", "target", "up"):
        if name in camera and not math.isclose(camera[name][1], 0.0, abs_tol=1e-9):
            yield f"camera.{name} {camera[name]} lies off the x-z plane (y != 0)"
