"""Figures for validation panels: optical flow in the HSV colour wheel, and force per link.

Figures are built with matplotlib.figure.Figure (no pyplot state), so they work headless and are
freed once the last reference goes.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.figure import Figure

from vtp.viz import flow_to_rgb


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
