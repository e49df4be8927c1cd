"""Shared visual conventions: the optical-flow colour wheel."""

from __future__ import annotations

import numpy as np
from matplotlib.colors import hsv_to_rgb


def flow_to_rgb(flow: np.ndarray, max_magnitude: float) -> np.ndarray:
    """Flow [..., 2] (dx, dy in pixels, image axes) -> uint8 RGB [..., 3].

    Hue is the direction (dx>0 red, going round the wheel with the angle atan2(dy, dx)); saturation
    is magnitude / max_magnitude clipped to 1, so zero flow is white. A fixed max_magnitude keeps
    colours comparable between true and predicted flow and across epochs.
    """
    if max_magnitude <= 0:
        raise ValueError(f"max_magnitude must be positive, got {max_magnitude}")
    flow = np.asarray(flow, dtype=np.float32)
    dx, dy = flow[..., 0], flow[..., 1]
    hue = (np.arctan2(dy, dx) / (2 * np.pi)) % 1.0
    sat = np.clip(np.hypot(dx, dy) / max_magnitude, 0.0, 1.0)
    hsv = np.stack([hue, sat, np.ones_like(hue)], axis=-1)
    return np.round(hsv_to_rgb(hsv) * 255).astype(np.uint8)

def flow_scale(norm) -> float:
    """The flow magnitude (px) at full colour saturation by default: 3 x the dataset's flow std."""
    return float(3 * norm.std["flow"].norm())
