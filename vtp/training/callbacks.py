"""Training callbacks that watch the latent spaces while a model trains.

``LatentSpaceMonitor`` logs the paper's Table 1 numbers and Fig. 4 panels to TensorBoard every few
validation epochs, on a fixed validation subset. In a LightningCLI yaml::

    trainer:
      callbacks:
        - class_path: vtp.training.callbacks.LatentSpaceMonitor
          init_args: {every_n_epochs: 5}
"""

from __future__ import annotations

import time

import lightning.pytorch as pl
import numpy as np
from lightning.pytorch.loggers import TensorBoardLogger
from lightning.pytorch.trainer.states import TrainerFn
from lightning.pytorch.utilities import rank_zero_warn

from vtp.analysis.latent import FORCE_SUMMARIES, PERPLEXITY_RULES, latent_results
from vtp.analysis.latent_plots import latent_figures
from vtp.analysis.loading import (
    PHYSICAL_KEYS,
    MissingForce,
    analysis_keys,
    collect_latents,
    model_normalization,
    ordered_batches,
)
from vtp.core.schema import CONTACT_THRESHOLD_N

FIGURE_TAGS = {
    "fig4_tsne": "latent/fig4_tsne",
    "fig4c_distance_force": "latent/fig4c_distance_force",
    "pca_spectrum": "latent/pca_spectrum",
}


class LatentSpaceMonitor(pl.Callback):
    """Mutual information, t-SNE, PCA and the projector for the encoded and conditioned latent spaces.

    At the end of every ``every_n_epochs``-th validation epoch (rank zero only, never in the sanity check)
    the model, in eval mode under no_grad, encodes a fixed validation subset: the first ``max_samples``
    samples of the val split, read in its fixed order. Logged:

    - scalars ``latent/mi_encoded``, ``latent/mi_conditioned``, ``latent/mi_gain_percent`` (Table 1) and
      ``latent/monitor_seconds`` (this callback's own cost);
    - figures (TensorBoard ``add_figure``): ``latent/fig4_tsne`` (the 2-D t-SNE of the encoded beside the
      conditioned space, coloured by force), ``latent/pca_spectrum``, ``latent/fig4c_distance_force``;
    - with ``log_embedding``, both spaces in TensorBoard's projector (tags ``latent/encoded`` and
      ``latent/conditioned``; metadata: force in N, contact yes/no, episode, step).

    Args:
        every_n_epochs: run at the end of epochs ``every_n_epochs - 1``, ``2 * every_n_epochs - 1``, ...
        max_samples: size of the fixed validation subset.
        force_summary: per-sample force, "total" (sum over links) or "max".
        perplexities: t-SNE perplexities swept each time (those >= the points embedded are dropped). One by
            default: each costs a t-SNE per space (the callback's cost: docs/results/benchmarks); sweep in
            `vtp analyze latent`.
        tsne_rule: "penalized" (Cao & Wang 2017) or "min_kl" (the paper's rule) picks the perplexity.
        tsne_max_points: seeded subsample of the subset that t-SNE embeds.
        tsne_iter: t-SNE iterations (sklearn's minimum is 250; its default, 1000, costs twice 500).
        seed: seed of the MI estimator, the t-SNE subsample and t-SNE itself.
        log_embedding: write the latents to TensorBoard's embedding projector.
    """

    def __init__(
        self,
        every_n_epochs: int = 5,
        max_samples: int = 1000,
        force_summary: str = "total",
        perplexities: list[int] = [30],  # noqa: B006 (LightningCLI shows list defaults; copied below)
        tsne_rule: str = "penalized",
        tsne_max_points: int = 500,
        tsne_iter: int = 500,
        seed: int = 0,
        log_embedding: bool = True,
    ):
        super().__init__()
        if every_n_epochs < 1 or max_samples < 4 or tsne_max_points < 4 or tsne_iter < 250:
            raise ValueError(
                "every_n_epochs must be >= 1, max_samples and tsne_max_points >= 4, tsne_iter >= 250; got "
                f"{every_n_epochs}, {max_samples}, {tsne_max_points}, {tsne_iter}"
            )
        if force_summary not in FORCE_SUMMARIES:
            raise ValueError(f"unknown force_summary {force_summary!r}; choose from {sorted(FORCE_SUMMARIES)}")
        if tsne_rule not in PERPLEXITY_RULES:
            raise ValueError(f"unknown tsne_rule {tsne_rule!r}; choose from {PERPLEXITY_RULES}")
        if not perplexities or any(p <= 0 for p in perplexities):
            raise ValueError(f"perplexities must be a non-empty list of positive numbers, got {perplexities}")
        self.every_n_epochs, self.max_samples, self.force_summary = every_n_epochs, max_samples, force_summary
        self.perplexities, self.tsne_rule = list(perplexities), tsne_rule
        self.tsne_max_points, self.tsne_iter, self.seed = tsne_max_points, tsne_iter, seed
        self.log_embedding = log_embedding
        self.durations: list[float] = []  # seconds per run, for whoever measures the overhead
        self.last_results: dict | None = None
        self._last_epoch: int | None = None
        self._disabled = False

    # --- when ----------------------------------------------------------------------------------------------

    def _due(self, trainer: pl.Trainer) -> bool:
        if self._disabled or trainer.sanity_checking or not trainer.is_global_zero:
            return False
        if trainer.state.fn != TrainerFn.FITTING:  # `vtp validate`: every call
            return True
        epoch = trainer.current_epoch
        if (epoch + 1) % self.every_n_epochs or self._last_epoch == epoch:  # once per epoch (val_check_interval < 1)
            return False
        return True

    def on_validation_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if not self._due(trainer):
            return
        self._last_epoch = trainer.current_epoch
        start = time.perf_counter()
        self._run(trainer, pl_module)
        self.durations.append(time.perf_counter() - start)
        if self.last_results is not None:
            pl_module.log("latent/monitor_seconds", self.durations[-1], rank_zero_only=True)

    # --- what ----------------------------------------------------------------------------------------------

    def _off(self, why: str) -> None:
        rank_zero_warn(f"LatentSpaceMonitor: {why}; the latent-space monitor is off for this run")
        self._disabled = True

    def _run(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self.last_results = None
        dm = trainer.datamodule
        if dm is None:
            return self._off("the trainer has no datamodule, through which this callback reads the val split")
        batches = ordered_batches(dm, "val", analysis_keys(pl_module), norm=model_normalization(pl_module),
                                  batch_size=getattr(dm, "batch_size", 256), max_samples=self.max_samples,
                                  stored=PHYSICAL_KEYS)
        try:
            latents = collect_latents(pl_module, batches)
        except MissingForce as err:
            return self._off(str(err))
        if len(latents) < 4:
            rank_zero_warn(f"LatentSpaceMonitor: {len(latents)} validation samples, at least 4 needed; skipped")
            return
        results = latent_results(
            latents, self.force_summary, self.perplexities, self.tsne_rule, self.tsne_max_points, self.tsne_iter,
            self.seed, tsne=True,
        )
        self.last_results = results
        mi = results["mi"]
        scalars = {"latent/mi_encoded": mi["mi_encoded"], "latent/mi_conditioned": mi["mi_conditioned"]}
        if mi["gain_percent"] is not None:
            scalars["latent/mi_gain_percent"] = mi["gain_percent"]
        for name, value in scalars.items():
            pl_module.log(name, float(value), rank_zero_only=True)

        tb = next((lg for lg in trainer.loggers if isinstance(lg, TensorBoardLogger)), None)
        if tb is None:
            return
        writer, step = tb.experiment, trainer.global_step
        epoch = trainer.current_epoch
        for name, fig in latent_figures(results, title=f"epoch {epoch}").items():
            if name in FIGURE_TAGS:
                writer.add_figure(FIGURE_TAGS[name], fig, step, close=True)
        if self.log_embedding:
            force, contact = np.asarray(results["force_values"]), np.asarray(results["contact"])
            header = [results["force_summary"], f"contact (total > {CONTACT_THRESHOLD_N} N)", "episode", "step"]
            metadata = [[f"{f:.4f}", "yes" if c else "no", str(int(e)), str(int(s))]
                        for f, c, e, s in zip(force, contact, latents.episode, latents.step)]
            for space in ("encoded", "conditioned"):
                writer.add_embedding(getattr(latents, space), metadata=metadata, metadata_header=header,
                                     global_step=step, tag=f"latent/{space}")
