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

import functools
import math
from collections.abc import Iterator, Mapping

import numpy as np

from vtp.core.config import ConfigError
from vtp.core.layout import Layout
from vtp.core.modalities import BATCH_KEYS, spec_of_key

FLOW_SIGNS = np.array([-1.0, 1.0], dtype=np.float32)  # (dx, dy) in pixels: dx along the image's columns
NOT_READINGS = frozenset({"episode", "step"})  # batch fields beside the readings, which stay as they are


def rule(key: str) -> str:
    """What the reflection does to batch key ``key``: its modality's spec's ``mirror`` (vtp.core.modalities:
    unchanged, signed, flip, flip_flow).

    Raises:
        KeyError: a key the reflection has no rule for (a silently unmirrored reading would be a wrong sample).
    """
    if key in NOT_READINGS:
        return "unchanged"
    if key not in BATCH_KEYS:
        raise KeyError(f"the mirror augmentation has no rule for batch key {key!r} (vtp.core.modalities: a "
                       "modality's spec names its mirror)")
    return spec_of_key(key).mirror


def flip_signs(key: str) -> np.ndarray | None:
    """The channel signs of a flipped image's key (flow's dx negated); None: all +1."""
    return FLOW_SIGNS if rule(key) == "flip_flow" else None


@functools.cache  # read on every training step of a mirror-augmented fit; a layout is frozen and hashable
def signed(layout: Layout) -> dict[str, np.ndarray]:
    """batch key -> the sign of each of its channels in the mirror image of a robot of ``layout`` (our finger's:
    the odd finger joints, about x, and q1 change sign; vtp.sim.layout.finger_layout), for the keys whose
    modality is signed (proprio, velocity, the action)."""
    if layout.mirror is None:
        raise ConfigError(f"{layout.describe()}: its layout declares no mirror image (``mirror`` null)")
    return {key: np.asarray(getattr(layout.mirror, spec_of_key(key).channels_of), np.float32)
            for key in BATCH_KEYS if rule(key) == "signed"}


def check_keys(keys) -> None:
    """Refuse a key the reflection has no rule for: a silently unmirrored reading would be a wrong sample."""
    if unknown := sorted(k for k in keys if k not in BATCH_KEYS and k not in NOT_READINGS):
        raise KeyError(f"the mirror augmentation has no rule for batch keys {unknown} (vtp.core.modalities: a "
                       "modality's spec names its mirror)")


def mirror_arrays(sample: Mapping[str, np.ndarray], layout: Layout) -> dict[str, np.ndarray]:
    """One sample (or a batch, leading dims) of a robot of ``layout``, in physical units and the stored layout
    (images [..., H, W, C]), reflected."""
    check_keys(sample)
    signs, out = signed(layout), {}
    for key, x in sample.items():
        if key in signs:
            x = x * signs[key]
        elif rule(key) in ("flip", "flip_flow"):
            x = x[..., ::-1, :]
            if (channel_signs := flip_signs(key)) is not None:
                x = x * channel_signs
        out[key] = np.ascontiguousarray(x).astype(np.asarray(sample[key]).dtype, copy=False)
    return out


def mirror_pose(position, orientation) -> tuple[list[float], list[float]]:
    """A body's pose (position, xyzw quaternion) reflected across the x-z plane."""
    (x, y, z), (qx, qy, qz, qw) = position, orientation
    return [x, -y, z], [-qx, qy, -qz, qw]


def require_symmetric(manifest: Mapping, root, what: str, hint: str = "", key: str | None = None) -> None:
    """Refuse ``what`` (an option that needs the reflection) for a dataset whose robot declares no mirror image
    or whose scene breaks it: a ConfigError naming the data folder and each problem its dataset.json shows."""
    from vtp.data.dataset_layout import layout_of

    if (reason := why_not_mirrored(layout_of(manifest), manifest.get("config", {}).get("sim", {}), root)) is not None:
        raise ConfigError(f"{what} needs the robot's mirror image, and {reason}" + hint, key=key)


def why_not_mirrored(layout: Layout, sim: Mapping | None, where) -> str | None:
    """Why the data of a robot of ``layout`` recorded in the scene ``sim`` (dataset.json's config.sim; None: not
    known) have no mirror image, as a clause naming ``where`` (the data folder); None where they have one."""
    if layout.mirror is None:
        return (f"the layout of {where} declares no mirror image (dataset.json's modalities.mirror: the sign of "
                "each proprio and action channel in it)")
    if problems := list(symmetry_problems(sim or {})):
        return (f"the scene of {where} is not mirror-symmetric across the x-z plane (vtp/data/mirror.py): its "
                f"dataset.json says {'; '.join(problems)}")
    return None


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
