"""PerceptionModule: trains PerceptionCVAE on the ELBO and reports errors in physical units.

Batches hold standardised tensors (see vtp.data.normalization); the module keeps the dataset statistics
as buffers, so a checkpoint can de-normalise on its own. Validation, test and predict use the mean latent.
Validation and test also score the force prediction by contact regime and as a contact detector
(vtp.model.contact_metrics: {stage}/force_rmse_onset, {stage}/contact_auroc_onset, ...).

The module takes the network's config whole (vtp.model.cvae.CVAEConfig, ``network``) and its data as a
``DataSource`` (the robot's layout, the statistics, the scene), which `vtp fit` links from the data module
(vtp.training.lightning_cli): it checks the two against each other once, here, when it is built.

The recipe's training targets and augmentation (the heads' ``contact_weight`` and ``distance_weight``,
``mirror``) may be ``auto``: the recipe's value (``recipe_value``) where the robot's data allow it, off where they
do not (``settle_auto``; what it turned off is in ``turned_off``, which `vtp fit` prints).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import lightning.pytorch as L
from torch import Tensor

from vtp.core.layout import Layout, LayoutError
from vtp.core.modalities import keys_for
from vtp.data.mirror import require_symmetric, why_not_mirrored
from vtp.data.normalization import Statistics
from vtp.model.augment import mirror_batch, random_shift
from vtp.model.cvae import CVAEConfig, CVAEOutput, in_range, physical_in_range, take
from vtp.model.dropout import follow_sensors, modality_dropouts, with_followers
from vtp.model.heads import AUTO_HEADS, HEAD_NAMES, HEADS_KEY, unserved
from vtp.model.losses import check_finite, elbo, with_heads
from vtp.model.metrics import FitMetrics
from vtp.model.noise import TrainingNoise
from vtp.model.optim import optimizer_and_schedule
from vtp.model.trained import build_cvae, physical_outputs

MIRROR_FIX = ": train with --model.init_args.mirror 0 (or auto: mirror images where the data have them)"
AUTO = "auto"  # a setting of AUTO_SETTINGS that is the recipe's where the robot's data allow it, off where not
# the settings that may be AUTO, their keys on the command line, and what their 0 leaves out
AUTO_SETTINGS = {**{name: f"the {HEAD_NAMES[name]} head is off" for name in AUTO_HEADS},
                 "mirror": "the mirror images are off"}
AUTO_KEYS = {**{name: f"{HEADS_KEY}.{name}" for name in AUTO_HEADS}, "mirror": "model.init_args.mirror"}


class DataSource:
    """What the training module needs of its data, handed over once when it is built: the robot's layout (which
    sizes a new network, and must match a trained one's), the statistics it standardises with (held as buffers,
    not hyperparameters), its dataset.json (the scene, whose symmetry the mirror images need) and its folder (to
    name it in a message). `vtp fit` links it from the data module (vtp.training.lightning_cli).

    Args:
        layout: the robot's (vtp.core.layout.Layout).
        normalization: the data's statistics; None: none (the module's stay the identity, or a checkpoint's).
        manifest: the data's dataset.json; None: not known (the layout alone decides the mirror images).
        where: the data, as a message names them (their folder).
    """

    def __init__(self, layout: Layout, normalization: Statistics | None = None, manifest: Mapping | None = None,
                 where: str = "the data"):
        self.layout, self.normalization, self.manifest, self.where = layout, normalization, manifest, where

    @classmethod
    def of(cls, datamodule: Any) -> DataSource | None:
        """What a data module offers the training module.

        Args:
            datamodule: a data module of vtp's (vtp.data.datamodule.ShardDataModule: ``layout``,
                ``normalization``, ``manifest``, ``root``), or another one.

        Returns:
            Its DataSource; None for a data module that has no ``layout`` (the model then needs ``layout``).
        """
        layout = getattr(datamodule, "layout", None)
        if not isinstance(layout, Layout):
            return None
        return cls(layout, getattr(datamodule, "normalization", None), getattr(datamodule, "manifest", None),
                   str(getattr(datamodule, "root", "the data")))

    @property
    def scene(self) -> Mapping | None:
        """The scene the data were recorded in (dataset.json's config.sim); None: not known."""
        return None if self.manifest is None else (self.manifest.get("config") or {}).get("sim")


def recipe_value(name: str, inputs: Sequence[str]) -> float:
    """What ``auto`` stands for where the data allow it (docs/guides/recipe.md): the contact head's weight 1; the
    distance head's 30 beside a camera, which the head asks to find the objects, and 10 without one, where a
    heavier head costs force (docs/results/recipe); each sample mirrored half the time.

    Args:
        name: a setting of AUTO_SETTINGS.
        inputs: the model's input modalities.

    Returns:
        The setting's value.
    """
    return {"contact_weight": 1.0, "distance_weight": 30.0 if "vision" in inputs else 10.0, "mirror": 0.5}[name]


def settle_auto(network: CVAEConfig, mirror: float | str, layout: Layout, sim: Mapping | None = None,
                where: str = "this dataset") -> tuple[CVAEConfig, float | str, dict[str, str]]:
    """The numbers the ``auto`` settings stand for on the data of a robot of ``layout``: the recipe's value where
    the data allow it, 0 where they do not.

    Args:
        network: the network's config, whose heads' weights may be auto.
        mirror: PerceptionModule's mirror probability, or auto.
        layout: the robot's.
        sim: the scene the data were recorded in (dataset.json's config.sim), whose symmetry the mirror images
            need; None: not known (the layout's mirror image alone decides).
        where: the data, as a reason names them (their folder).

    Returns:
        (the network with numbers for weights, the mirror probability, {setting: why it is 0} for each auto
        setting the data turned off).
    """
    given = {"contact_weight": network.heads.contact_weight, "distance_weight": network.heads.distance_weight,
             "mirror": mirror}
    settled, off = {}, {}
    for name in AUTO_SETTINGS:
        if given[name] != AUTO:
            continue
        reason = (why_not_mirrored(layout, sim, where) if name == "mirror"
                  else unserved(name, layout, network.outputs, where))
        settled[name] = 0.0 if reason else recipe_value(name, network.inputs)
        if reason is not None:
            off[name] = reason
    heads = {k: v for k, v in settled.items() if k in AUTO_HEADS}
    return network.replace(heads=heads) if heads else network, settled.get("mirror", mirror), off


def robot_of(layout: Mapping | Layout | None, data: DataSource | None, network: CVAEConfig) -> Layout:
    """The robot a model is built for, checked against its data in one place: ``layout`` (a trained network's,
    Layout.to_json) where given, which must be the data's for every modality ``network`` uses; the data's
    otherwise.

    Raises:
        ValueError: neither given, or a layout of another robot than the data's, naming what differs and the fix.
    """
    if layout is None:
        if data is None:
            raise ValueError("PerceptionModule needs the robot it is sized for: give data=DataSource.of(datamodule) "
                             "or layout=datamodule.layout.to_json()")
        return data.layout
    try:
        model = layout if isinstance(layout, Layout) else Layout.from_json(layout, "the model's layout")
    except LayoutError as err:
        raise ValueError(str(err)) from None
    used = [*network.inputs, *network.outputs, *(["force"] if any(dataclasses.astuple(network.heads)) else [])]
    if data is not None and (differences := model.differences(data.layout, used)):
        raise ValueError(f"the model was trained on {model.describe()}, and {data.where} holds "
                         f"{data.layout.describe()} ({'; '.join(differences)}): give it data of the robot it was "
                         "trained on")
    return model


class PerceptionModule(L.LightningModule):
    """The LightningModule `vtp fit` trains: [`PerceptionCVAE`][vtp.model.cvae.PerceptionCVAE] on the ELBO (the
    reconstruction of s_t+1 and the KL of the encoded latent), plus the optional heads' losses, with the data's
    statistics held as buffers so that a checkpoint predicts in physical units on its own.

    Raises:
        ValueError: a weight, rate or probability out of its range, loss weights or absent inputs that name no
            output or input, and whatever [`PerceptionCVAE`][vtp.model.cvae.PerceptionCVAE] refuses.
    """

    def __init__(
        self,
        network: CVAEConfig = CVAEConfig(),  # noqa: B008 (frozen: one default shared is safe)
        beta: float = 1e-3,
        kl_warmup_steps: int = 1000,
        free_bits: float = 0.0,
        loss_weights: dict[str, float] | None = None,
        lr: float = 1e-3,
        weight_decay: float = 0.0,
        lr_schedule: Literal["constant", "cosine"] = "cosine",
        lr_warmup_epochs: int = 0,
        lr_min_ratio: float = 0.01,
        modality_dropout: dict[str, float] | None = None,
        absent_inputs: list[str] | None = None,
        image_shift: int = 0,
        mirror: float | Literal["auto"] = 0.0,
        keyed_noise: bool = False,
        layout: dict | None = None,
        data: DataSource | None = None,
    ):
        """
        Args:
            network: the network's settings (vtp.model.cvae.CVAEConfig: inputs, outputs, sizes, the heads'
                weights), which the checkpoint keeps whole; ``--model.init_args.network.latent_dim 8`` on the
                command line, ``network: {latent_dim: 8}`` in yaml; the heads' weights (vtp.model.heads.Heads)
                under ``network.heads``.
            beta: weight of the KL term, reached after `kl_warmup_steps` of linear ramp from 0 (training only;
                val/test losses use `beta` itself so that they compare across epochs).
            kl_warmup_steps: training steps of the linear ramp of the KL weight from 0 to `beta`.
            free_bits: nats per latent dimension below which the (batch-mean) KL of that dimension is not penalised.
            loss_weights: per output modality weight of its reconstruction MSE; missing ones weigh 1.
            lr: the AdamW learning rate.
            weight_decay: AdamW's weight decay.
            lr_schedule: "cosine": linear warm-up over `lr_warmup_epochs`, then cosine decay, epoch by epoch, to
                `lr * lr_min_ratio` in the last of `trainer.max_epochs`; "constant": `lr` throughout. (Per epoch, not
                per step: a step schedule needs the epoch's length before the fit starts, and asking Lightning for
                it builds the train loader before a resumed run restores its epoch, which then replayed one.)
            lr_warmup_epochs: epochs of linear warm-up of the learning rate (the cosine schedule).
            lr_min_ratio: the cosine schedule's last learning rate, as a fraction of `lr`.
            modality_dropout: per input, the probability that a training sample lacks it ({vision: 0.3, proprio: 0.3});
                a learned code stands in for its encoder's. Velocity is absent wherever proprio is (it is proprio's
                change). Off by default, as in the paper.
            absent_inputs: inputs that validation, test and predict go without (the model must have been trained with
                modality_dropout for them): `vtp test ... --model.init_args.absent_inputs [vision]`. An output predicted
                as the change of an absent input (proprio) is then not predicted.
            image_shift: training only, shift each camera image by a random offset of up to this many pixels
                (vtp.model.augment, DrQ's augmentation); 0: off.
            mirror: training only, the probability that a sample is replaced by its mirror image across the scene's
                plane of symmetry (vtp.data.mirror: the same physics, a box layout and a motion the data may not
                hold); 0: off. Refused for data whose layout declares no mirror image or whose scene is not
                mirror-symmetric; auto: 0.5 for data that have a mirror image, 0 for the others.
            keyed_noise: draw each training sample's latent noise and modality dropout from its (episode, step),
                the global step and the run's seed (vtp.model.noise) instead of torch's generator: a DDP fit with
                half the batch per rank then computes what one process does with the whole batch. Needs the batch's
                ``episode`` and ``step`` (every vtp data module gives them). The augmentations (``image_shift``,
                ``mirror``) still draw from torch's generator.
            layout: the robot the network is sized for (vtp.core.layout.Layout.to_json), which stays in its
                checkpoints; None: the data's (``data``). A checkpoint's must be the data's robot. The ranges it
                declares for a channel (a touch sensor's force >= 0) keep the predictions in them
                (vtp.model.cvae.in_range); the loss reads the decoders' own outputs.
            data: what the module needs of its data (``DataSource``: layout, statistics, dataset.json, folder),
                which `vtp fit` links from the data module; in Python ``data=DataSource.of(datamodule)``. It sizes
                a new network, settles the ``auto`` settings and fills the statistics' buffers; None: give
                ``layout``, and the statistics stay the identity until ``set_normalization``.
        """
        super().__init__()
        self.save_hyperparameters(ignore=["data"])  # the statistics are buffers, not hyperparameters
        where = data.where if data is not None else "this dataset"
        network = CVAEConfig.of(network)
        robot = robot_of(layout, data, network)
        network, mirror, self.turned_off = settle_auto(network, mirror, robot,
                                                       data.scene if data is not None else None, where)
        # what the checkpoint and hparams.yaml keep: numbers for auto, the robot's layout
        self.save_hyperparameters({"network": network.to_dict(), "mirror": mirror, "layout": robot.to_json()})
        if beta < 0 or free_bits < 0 or kl_warmup_steps < 0:
            raise ValueError(f"beta, free_bits and kl_warmup_steps must be >= 0, got {beta}, {free_bits}, "
                             f"{kl_warmup_steps}")
        if image_shift < 0:
            raise ValueError(f"image_shift must be >= 0 pixels, got {image_shift}")
        if not 0 <= mirror <= 1:
            raise ValueError(f"mirror is a probability, in [0, 1]; got {mirror}")
        if not lr > 0 or weight_decay < 0 or lr_warmup_epochs < 0 or not 0 <= lr_min_ratio <= 1:
            raise ValueError(f"need lr > 0, weight_decay >= 0, lr_warmup_epochs >= 0 and 0 <= lr_min_ratio <= 1; got "
                             f"{lr}, {weight_decay}, {lr_warmup_epochs}, {lr_min_ratio}")
        self.heads = network.heads.check(network.outputs, robot if data is not None else None, where)
        if mirror and data is not None and data.manifest is not None:
            require_symmetric(data.manifest, where, f"mirror {mirror}", hint=MIRROR_FIX, key="model.init_args.mirror")
        inputs = list(network.inputs)
        self.dropout = modality_dropouts(modality_dropout or {}, inputs)
        self.absent = with_followers(absent_inputs or [], inputs)
        if untrained := sorted(set(self.absent) - set(self.dropout)):
            raise ValueError(f"absent_inputs {untrained} need a model trained with modality_dropout for them")
        self.model = build_cvae(self.hparams)
        self.network, self.layout = network, self.model.layout
        # batch keys beyond the inputs' and outputs' (vtp.data.datamodule reads them): the distance heads' targets
        self.extra_batch_keys = self.heads.extra_batch_keys
        self.inputs, self.outputs = self.model.inputs, self.model.outputs
        weights = dict(loss_weights or {})
        if unknown := sorted(set(weights) - set(self.outputs)):
            raise ValueError(f"loss_weights for {unknown}, which are not outputs; outputs: {self.outputs}")
        self.loss_weights = {m: float(weights.get(m, 1.0)) for m in self.outputs}

        self.stats = Statistics(self.layout)  # identity until given: the data's, or a checkpoint's state dict
        if data is not None and data.normalization is not None:
            self.set_normalization(data.normalization)

        self.metrics = FitMetrics(self.outputs, self.layout)
        self.noise = TrainingNoise(keyed_noise, network.latent_dim)

    def batch_keys(self, available: Sequence[str] | None = None) -> list[str]:
        """The batch keys this model reads: its inputs', its outputs' targets and persistence, and its heads'.

        Args:
            available: the file names the data hold (dataset.json's ``keys``), which adds the partner keys where
                the data have them; None: not known.

        Returns:
            Batch keys, for the data module's ``keys``.
        """
        return keys_for(self.inputs, self.outputs, available, self.extra_batch_keys)

    # --- normalisation -------------------------------------------------------------------------------------

    def normalization(self) -> Statistics:
        """The statistics the model standardises and restores with, to de-standardise predictions into physical
        units.

        Returns:
            The dataset's statistics (the identity until the data's or a checkpoint's are given).
        """
        return self.stats

    def set_normalization(self, stats: Statistics) -> None:
        """Standardise and restore with a dataset's statistics (what building the module with ``data`` does): the
        very object the data module standardises the batches with, where it has this robot's modalities.

        Args:
            stats: the statistics to standardise and de-standardise with.
        """
        self.stats = stats.for_layout(self.layout)

    # --- loss ----------------------------------------------------------------------------------------------

    def forward(self, batch: Mapping[str, Tensor], sample: bool = False) -> CVAEOutput:
        """The model on a batch, in standardised units.

        Args:
            batch: standardised tensors by modality, with the action (and the heads' targets, where it has them).
            sample: draw the latent (as training does); False: its mean.

        Returns:
            The model's predictions, latents and head outputs.
        """
        return self.model(batch, sample=sample)

    def beta_at(self, step: int) -> float:
        """The KL term's weight at a training step: ``beta`` after a linear ramp over ``kl_warmup_steps``.

        Args:
            step: the global training step.

        Returns:
            The weight.
        """
        warmup = self.hparams.kl_warmup_steps
        return self.hparams.beta * (min(1.0, step / warmup) if warmup > 0 else 1.0)

    def augment(self, batch: Mapping[str, Tensor]) -> Mapping[str, Tensor]:
        """A training batch as the loss sees it: mirror images (``mirror``, inputs and targets together), then
        shifted camera images (``image_shift``, the input only).

        Args:
            batch: standardised tensors by modality, with the action (and the heads' targets, where it has them).

        Returns:
            The augmented batch (the same batch where both are off).
        """
        if self.hparams.mirror:
            batch = mirror_batch(batch, self.normalization(), self.hparams.mirror, self.layout)
        if self.hparams.image_shift and "vision" in batch:
            batch = {**batch, "vision": random_shift(batch["vision"], self.hparams.image_shift)}
        return batch

    def _run(self, batch: Mapping[str, Tensor], train: bool) -> CVAEOutput:
        """The model on a batch: training samples z and drops inputs (modality_dropout); the other stages use
        the mean latent, without the absent_inputs."""
        if train:
            n = len(take(batch, "action"))
            absent = {m: self.noise.uniform(batch, n, 1 + i, self.global_step, self.device) < p
                      for i, (m, p) in enumerate(self.dropout.items()) if p > 0}
            absent = follow_sensors(absent, self.dropout)
            eps = self.noise.latent(batch, self.global_step, self.device)
            return self.model(batch, sample=True, absent=absent or None, noise=eps)
        if self.absent:
            batch = {k: v for k, v in batch.items() if k not in self.absent}
        return self.model(batch, sample=False)

    def compute_loss(self, batch: Mapping[str, Tensor], stage: str) -> tuple[Tensor, dict[str, Tensor], CVAEOutput]:
        """ELBO in standardised space, then the heads' terms (vtp.model.losses); training samples z, other stages
        use the mean.

        Args:
            batch: standardised tensors by modality, with the action (and the heads' targets, where it has them).
            stage: train, val, test or predict.

        Returns:
            (loss, its terms by name, the model's output).

        Raises:
            FloatingPointError: a loss or term that is not finite (a diverged fit), naming the step.
        """
        out = self._run(batch, train=stage == "train")
        beta = self.beta_at(self.global_step) if stage == "train" else self.hparams.beta
        loss, terms = elbo(out, batch, self.loss_weights, beta, self.hparams.free_bits)
        loss = with_heads(loss, terms, out, batch, self.heads, self.normalization())
        check_finite(stage, self.global_step, batch, {"loss": loss, **terms})
        return loss, terms, out

    # --- steps ---------------------------------------------------------------------------------------------

    def _log_step(self, stage: str, batch: Mapping[str, Tensor], loss: Tensor, terms: dict[str, Tensor]) -> None:
        n, sync = len(take(batch, "action")), stage != "train"
        self.log(f"{stage}/loss", loss, batch_size=n, prog_bar=True, sync_dist=sync)
        self.log_dict({f"{stage}/{k}": v for k, v in terms.items()}, batch_size=n, sync_dist=sync)

    def _update_metrics(
        self, stage: str, batch: Mapping[str, Tensor], out: CVAEOutput
    ) -> dict[str, tuple[Tensor, Tensor]]:
        """Update the physical-unit metrics; returns {modality: (true, predicted)} in physical units."""
        norm = self.normalization()  # the predictions the metrics score are kept in the layout's ranges
        return self.metrics.update(stage, batch, in_range(out, norm, self.layout), norm, self.log)

    def _logs_this_step(self, batch_idx: int) -> bool:
        """Whether this training step logs: the steps Lightning writes (every `log_every_n_steps`) and each
        epoch's first. A `self.log` call and the train RMSE update cost more on a CPU than a proprioception
        model's whole step (docs/results/benchmarks); so `train/*` are sampled on those steps (the epoch's train
        RMSE too)."""
        every = self.trainer.log_every_n_steps if self._trainer is not None else 1
        return batch_idx == 0 or (self.global_step + 1) % max(every, 1) == 0

    def training_step(self, batch: Mapping[str, Tensor], batch_idx: int) -> Tensor:
        """One training step: augment, the loss, and on logging steps the losses and the RMSE in physical units.

        Args:
            batch: standardised tensors by modality, with the action (and the heads' targets, where it has them).
            batch_idx: the batch's index in the epoch.

        Returns:
            The loss to minimise.
        """
        batch = self.augment(batch)
        loss, terms, out = self.compute_loss(batch, "train")
        if self._logs_this_step(batch_idx):
            self._log_step("train", batch, loss, terms)
            self.log("train/beta", self.beta_at(self.global_step), batch_size=len(take(batch, "action")))
            self._update_metrics("train", batch, out)
        return loss

    def _eval_step(self, stage: str, batch: Mapping[str, Tensor]) -> dict[str, tuple[Tensor, Tensor]]:
        loss, terms, out = self.compute_loss(batch, stage)
        self._log_step(stage, batch, loss, terms)
        return self._update_metrics(stage, batch, out)

    def validation_step(self, batch: Mapping[str, Tensor], batch_idx: int, dataloader_idx: int = 0) -> dict:
        """One validation step: log the losses and update the physical-unit metrics.

        Args:
            batch: standardised tensors by modality, with the action (and the heads' targets, where it has them).
            batch_idx: the batch's index in the epoch.
            dataloader_idx: the loader's index (one loader: 0).

        Returns:
            {modality: (true, predicted)} in physical units, for callbacks (vtp.training.figures.PredictionFigures).
        """
        return self._eval_step("val", batch)

    def test_step(self, batch: Mapping[str, Tensor], batch_idx: int, dataloader_idx: int = 0) -> None:
        """One test step: log the losses and update the physical-unit metrics.

        Args:
            batch: standardised tensors by modality, with the action (and the heads' targets, where it has them).
            batch_idx: the batch's index in the epoch.
            dataloader_idx: the loader's index (one loader: 0).
        """
        self._eval_step("test", batch)

    def predict_step(self, batch: Mapping[str, Tensor], batch_idx: int, dataloader_idx: int = 0) -> dict[str, Tensor]:
        """The predictions of one batch, from the mean latent and without the absent inputs.

        Args:
            batch: standardised tensors by modality, with the action (and the heads' targets, where it has them).
            batch_idx: the batch's index.
            dataloader_idx: the loader's index (one loader: 0).

        Returns:
            Physical-unit predictions named as vtp.core.modalities names them (vtp.model.trained.physical_outputs:
                ``next_proprio``, ``next_force``, ``flow``, the heads', the latents), and the samples' episode and
                step.
        """
        result = physical_in_range(physical_outputs(self._run(batch, train=False), self.normalization()), self.layout)
        result.update({k: batch[k] for k in ("episode", "step") if k in batch})
        return result

    # --- epoch ends ----------------------------------------------------------------------------------------

    @property
    def per_channel_rmse(self) -> dict[str, dict[str, list[float]]]:
        """stage -> modality -> the RMSE of each channel, from the stage's last pass."""
        return self.metrics.per_channel_rmse

    def on_validation_epoch_end(self) -> None:
        """Log the validation pass's metrics (RMSE per modality and channel, the contact regimes)."""
        self.metrics.epoch_end("val", self.log, self.log_dict)

    def on_test_epoch_end(self) -> None:
        """Log the test pass's metrics (RMSE per modality and channel, the contact regimes)."""
        self.metrics.epoch_end("test", self.log, self.log_dict)

    def configure_optimizers(self) -> Any:
        """AdamW with the ``lr_schedule`` (vtp.model.optim), over ``trainer.max_epochs``.

        Returns:
            Lightning's optimizer and learning-rate scheduler configuration.
        """
        return optimizer_and_schedule(self.parameters(), self.hparams, self.trainer.max_epochs)
