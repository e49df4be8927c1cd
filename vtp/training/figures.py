"""Validation panels in TensorBoard (the PredictionFigures callback): optical flow in the HSV colour
wheel, and force per sensor, named as the robot's layout names them.

Figures are built with matplotlib.figure.Figure (no pyplot state), so they work headless and are
freed once the last reference goes.
"""

from __future__ import annotations

from collections.abc import Sequence

import lightning.pytorch as L
import numpy as np
from lightning.pytorch.callbacks import Callback
from lightning.pytorch.loggers import TensorBoardLogger
from matplotlib.figure import Figure

from vtp.core.flow_colours import flow_scale, flow_to_rgb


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
    """True vs predicted next force per sensor (a link, for our finger), [N, sensors] in N, one panel per sample;
    ``names``: the sensors' (the layout's force channels)."""
    n, sensors = true.shape
    x = np.arange(sensors)
    fig = Figure(figsize=(8, 1.8 * n), layout="constrained")
    axes = fig.subplots(n, 1, squeeze=False, sharex=True)[:, 0]
    for i, ax in enumerate(axes):
        ax.bar(x - 0.2, true[i], width=0.4, label="true")
        ax.bar(x + 0.2, pred[i], width=0.4, label="predicted")
        ax.set_ylabel(f"#{i} force [N]", fontsize=8)
    axes[0].legend(fontsize=7)
    axes[-1].set_xticks(x, list(names), rotation=90, fontsize=7)
    return fig



class PredictionFigures(Callback):
    """TensorBoard panels of the first validation batch, true vs predicted, at each validation epoch's end
    (not in the sanity check): force per sensor, and flow where it is an output. It also registers the
    ``hp/val_rmse_*`` metrics of TensorBoard's hparams tab at the start of a fit: each output's, and each of its
    unit groups' (``hp/val_rmse_proprio_rad``, vtp.model.metrics). `vtp fit` adds it.

    Args:
        n_samples: samples of the first validation batch drawn.
        flow_max: flow magnitude (pixels) at full colour saturation; None: 3 x the dataset flow std.
    """

    def __init__(self, n_samples: int = 4, flow_max: float | None = None):
        if n_samples < 1:
            raise ValueError(f"PredictionFigures: n_samples must be >= 1, got {n_samples}")
        self.n_samples, self.flow_max = n_samples, flow_max
        self._batch: dict[str, tuple[np.ndarray, np.ndarray]] | None = None

    @staticmethod
    def _tensorboard(trainer: L.Trainer) -> TensorBoardLogger | None:
        return next((lg for lg in trainer.loggers if isinstance(lg, TensorBoardLogger)), None)

    def on_fit_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if (tb := self._tensorboard(trainer)) is not None:
            names = pl_module.metrics.rmse_names()  # every RMSE FitMetrics logs as hp/val_*
            tb.log_hyperparams(pl_module.hparams, {f"hp/val_{name}": float("nan") for name in names})

    def on_validation_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._batch = None

    def on_validation_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0) -> None:
        if self._batch is None and isinstance(outputs, dict):  # {modality: (true, predicted)} in physical units
            k = self.n_samples
            self._batch = {m: (t[:k].float().cpu().numpy(), p[:k].float().cpu().numpy())
                           for m, (t, p) in outputs.items()}

    def on_validation_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        tb, batch, self._batch = self._tensorboard(trainer), self._batch, None
        if batch is None or tb is None or trainer.sanity_checking or not trainer.is_global_zero:
            return
        if not hasattr(tb.experiment, "add_figure"):
            return
        step = trainer.global_step
        if "flow" in batch:
            scale = self.flow_max if self.flow_max is not None else flow_scale(pl_module.normalization())
            tb.experiment.add_figure("val/figure_flow", flow_figure(*batch["flow"], scale), step, close=True)
        if "force" in batch:
            names = pl_module.layout.channel_names("force")  # the sensors of the robot the model is fitted to
            tb.experiment.add_figure("val/figure_force", force_figure(*batch["force"], names), step, close=True)
