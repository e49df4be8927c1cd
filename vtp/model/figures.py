"""Figures for validation panels: optical flow in the HSV colour wheel, and force per link.

Figures are built with matplotlib.figure.Figure (no pyplot state), so they work headless and are
freed once the last reference goes.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.colors import hsv_to_rgb
from matplotlib.figure import Figure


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


def flow_figure(true: np.ndarray, pred: np.ndarray, max_magnitude: float) -> Figure:
    """True vs predicted flow, [N, 2, H, W] in pixels, one row per sample."""
    n = len(true)
    fig = Figure(figsize=(4, 2 * n), layout="constrained")
    axes = fig.subplots(n, 2, squeeze=False)
    for i in range(n):
        for ax, flow, title in ((axes[i, 0], true[i], "true"), (axes[i, 1], pred[i], "predicted")):
            ax.imshow(flow_to_rgb(np.moveaxis(flow, 0, -1), max_magnitude))
            ax.set_title(f"{title} #{i}", fontsize=8)
            ax.set_axis_off()
    fig.suptitle(f"flow, saturation at {max_magnitude:.2g} px", fontsize=9)
    return fig


def force_figure(true: np.ndarray, pred: np.ndarray, names: Sequence[str]) -> Figure:
    """True vs predicted next force per link, [N, links] in N, one panel per sample."""
    n, links = true.shape
    x = np.arange(links)
    fig = Figure(figsize=(8, 1.8 * n), layout="constrained")
    axes = fig.subplots(n, 1, squeeze=False, sharex=True)[:, 0]
    for i, ax in enumerate(axes):
        ax.bar(x - 0.2, true[i], width=0.4, label="true")
        ax.bar(x + 0.2, pred[i], width=0.4, label="predicted")
        ax.set_ylabel(f"#{i} force [N]", fontsize=8)
    axes[0].legend(fontsize=7)
    axes[-1].set_xticks(x, list(names), rotation=90, fontsize=7)
    return fig
