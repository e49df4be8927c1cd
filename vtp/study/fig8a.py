"""The paper's Fig. 8A from a study's summary: test RMSE per modality case against latent size, with the spread
over seeds."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vtp.core.cases import CASE_LABELS
from vtp.core.files import save_figure
from vtp.core.layout import Layout
from vtp.core.modalities import units
from vtp.study.summary import case_order

PANELS = (("proprio", "proprioception RMSE [{}, pooled]"), ("force", "force RMSE [{}]"))


def fig8a(summary: list[dict], path: Path, spread: str = "std", layout: Layout | None = None) -> Path:
    """Fig. 8A: RMSE of proprioception and of force against latent size, per modality case, over seeds; the axes
    in the units of ``layout``, the robot of the study's data."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    latents = sorted({c["latent_dim"] for c in summary})
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for ax, (modality, label) in zip(axes, PANELS):
        label = label.format(units(layout)[modality])
        key, base_key = f"test/rmse_{modality}", f"test/baseline_rmse_{modality}"
        for i, case in enumerate(case_order({c["case"] for c in summary})):
            cells = [c for c in summary if c["case"] == case and c[key]["n"]]
            if not cells:
                continue
            x = np.array([c["latent_dim"] for c in cells], float)
            mean = np.array([c[key]["mean"] for c in cells])
            if spread == "minmax":
                low, high = np.array([c[key]["min"] for c in cells]), np.array([c[key]["max"] for c in cells])
            else:
                std = np.array([c[key]["std"] if c[key]["std"] is not None else 0.0 for c in cells])
                low, high = mean - std, mean + std
            line, = ax.plot(x, mean, "o-", color=f"C{i}", label=CASE_LABELS.get(case, case))
            ax.fill_between(x, low, high, color=line.get_color(), alpha=0.2, linewidth=0)
        baselines = [c[base_key]["mean"] for c in summary if c[base_key]["n"]]
        if baselines:
            ax.axhline(float(np.mean(baselines)), color="0.4", linestyle="--", label="persistence (s_t+1 = s_t)")
        if latents:
            ax.set_xscale("log", base=2)
            ax.set_xticks(latents, [str(v) for v in latents])
            ax.minorticks_off()
        ax.set(xlabel="latent size", ylabel=label, title=modality)
        ax.grid(alpha=0.3)
    band = "min-max" if spread == "minmax" else "±1 std"
    axes[0].legend(fontsize=8, title=f"mean over seeds, band {band}", title_fontsize=8)
    try:
        save_figure(fig, path, dpi=120)
    finally:
        plt.close(fig)
    return path
