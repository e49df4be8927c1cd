"""PerceptionModule: trains PerceptionCVAE on the ELBO and reports errors in physical units.

Batches hold standardised tensors (see vtp.data.normalization); the module keeps the dataset statistics
as buffers, so a checkpoint can de-normalise on its own. Validation, test and predict use the mean latent.
Validation and test also score the force prediction by contact regime and as a contact detector
(vtp.model.contact_metrics: {stage}/force_rmse_onset, {stage}/contact_auroc_onset, ...).

The recipe's training targets and augmentation (``contact_weight``, ``distance_weight``, ``mirror``) may be
``auto``: the recipe's value (``recipe_value``) where the robot's data allow it, off where they do not
(``settle_auto``, which `vtp fit` applies to the data it is given and says what it turned off).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Literal

import lightning.pytorch as L
from lightning.pytorch.utilities import rank_zero_info, rank_zero_warn
from torch import Tensor

from vtp.core.layout import Layout
from vtp.data.mirror import require_symmetric, why_not_mirrored
from vtp.data.normalization import Normalization
from vtp.model.augment import mirror_batch, random_shift
from vtp.model.cvae import DEFAULTS, CVAEOutput, in_range, physical_in_range, take
from vtp.model.dropout import follow_sensors, modality_dropouts, with_followers
from vtp.model.heads import AUTO_HEADS, HEAD_NAMES, Heads, unserved
from vtp.model.losses import check_finite, elbo, with_heads
from vtp.model.metrics import FitMetrics
from vtp.model.noise import TrainingNoise
from vtp.model.optim import optimizer_and_schedule
from vtp.model.statistics import Statistics, rename_old_keys
from vtp.model.trained import build_cvae, layout_of_hparams, physical_outputs

MIRROR_FIX = ": train with --model.init_args.mirror 0 (or auto: mirror images where the data have them)"
AUTO = "auto"  # a setting of AUTO_SETTINGS that is the recipe's where the robot's data allow it, off where not
# the settings that may be AUTO, and what their 0 leaves out
AUTO_SETTINGS = {**{name: f"the {HEAD_NAMES[name]} head is off" for name in AUTO_HEADS},
                 "mirror": "the mirror images are off"}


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


def refuse_unserved(hparams: Mapping, layout: Layout, manifest: Mapping, where) -> None:
    """Refuse a head or the mirror images that PerceptionModule's arguments ``hparams`` ask of data that cannot
    serve them (those of a robot of ``layout``, whose dataset.json is ``manifest``): ValueError naming the data
    folder ``where`` and the fix."""
    Heads.from_hparams(hparams).check(hparams["outputs"], layout, str(where))
    if hparams.get("mirror"):
        require_symmetric(manifest, where, f"mirror {hparams['mirror']}", hint=MIRROR_FIX, key="model.init_args.mirror")


def settle_auto(hparams: Mapping, layout: Layout, sim: Mapping | None = None,
                where: str = "this dataset") -> dict[str, tuple[float, str | None]]:
    """The number each ``auto`` setting of PerceptionModule's arguments stands for on the data of a robot of
    ``layout``: the recipe's value where the data allow it, 0 where they do not.

    Args:
        hparams: PerceptionModule's arguments (inputs and outputs among them).
        layout: the robot's.
        sim: the scene the data were recorded in (dataset.json's config.sim), whose symmetry the mirror images
            need; None: not known (the layout's mirror image alone decides).
        where: the data, as a reason names them (their folder).

    Returns:
        Setting -> (its number, why it is 0, or None where it is the recipe's), for each setting that is auto.
    """
    settled = {}
    for name in AUTO_SETTINGS:
        if hparams.get(name) != AUTO:
            continue
        reason = (why_not_mirrored(layout, sim, where) if name == "mirror"
                  else unserved(name, layout, hparams["outputs"], where))
        settled[name] = (0.0 if reason else recipe_value(name, hparams["inputs"]), reason)
    return settled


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
        inputs: list[str] = ["vision", "proprio"],  # noqa: B006 (LightningCLI shows list defaults; copied below)
        outputs: list[str] = ["proprio", "force"],  # noqa: B006
        latent_dim: int = DEFAULTS.latent_dim,
        code_dim: int = DEFAULTS.code_dim,
        hidden_dim: int = DEFAULTS.hidden_dim,
        depth: int = DEFAULTS.depth,
        cnn_channels: list[int] = list(DEFAULTS.cnn_channels),  # noqa: B006, B008 (a copy of the one default)
        logvar_min: float = DEFAULTS.logvar_min,
        logvar_max: float = DEFAULTS.logvar_max,
        residual: bool = DEFAULTS.residual,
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
        contact_weight: float | Literal["auto"] = 0.0,
        distance_weight: float | Literal["auto"] = 0.0,
        variance_weight: float = 0.0,
        next_distance_weight: float = 0.0,
        keyed_noise: bool = False,
        layout: dict | None = None,
    ):
        """
        Args:
            inputs: the input modalities, of vision (the camera image), proprio, velocity (proprio's change over
                the last step) and force; one encoder each.
            outputs: the output modalities at t+1, of proprio, force and flow; one decoder each.
            latent_dim: size of the encoded and of the conditioned latent space.
            code_dim: size of each encoder's code, before fusion.
            hidden_dim: width of every MLP's hidden layers (encoders, fusion, conditioning, decoders).
            depth: hidden layers per MLP (>= 1, so that fusion and conditioning are non-linear).
            cnn_channels: channels of the image encoder's convolutions, first to last (the flow decoder's,
                reversed).
            logvar_min: lower bound of the encoded latent's log-variance.
            logvar_max: upper bound of the encoded latent's log-variance.
            residual: predict an output that is also an input (proprioception) as a change of its state at t,
                s_t+1 = s_t + decoder(c); False decodes s_t+1 directly, as the paper's model does.
            beta: weight of the KL term, reached after `kl_warmup_steps` of linear ramp from 0 (training only;
                val/test losses use `beta` itself so that they compare across epochs).
            kl_warmup_steps: training steps of the linear ramp of the KL weight from 0 to `beta`.
            free_bits: nats per latent dimension below which the (batch-mean) KL of that dimension is not penalised.
            loss_weights: per output modality weight of its reconstruction MSE; missing ones weigh 1.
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
            contact_weight: weight of the contact head's loss, the binary cross-entropy of each link's contact at t+1
                (force above the contact threshold, vtp.data.stats); 0: no head. With the head, the contact metrics
                (onset AUROC, ...) score its probabilities, not the predicted force. auto: 1 where the data hold
                force and force is an output, 0 elsewhere.
            distance_weight: weight of the distance head's loss, the MSE of each link's distance to the nearest box at
                t (object_distance.npy, schema-2 data, over its 0.1 m clip) decoded from the encoded latent; 0: no
                head. auto: where the data hold object_distance.npy, 30 with vision among the inputs and 10
                without (``recipe_value``); 0 elsewhere. A training target only, never an input: it asks the
                encoded state to hold where the boxes are. Validation and test log its RMSE in m
                ({stage}/rmse_object_distance).
            variance_weight: weight of the variance head's loss, the Gaussian negative log-likelihood of each link's
                next-force error (the force prediction's, held fixed) under the head's variance; 0: no head. The head
                reads the conditioned latent detached, so the model and its force predictions are what they would be
                without it: it only learns how far off they are, state by state and action by action (the
                aleatoric variance of PETS, Chua et al. 2018), for a planner that scores the expected cost.
            next_distance_weight: weight of the next-distance head's loss, the MSE of each link's distance to the
                nearest box at t+1 (the episode's next object_distance.npy; needs ``in_memory`` data) decoded from the
                conditioned latent; 0: no head. A planner scores it ahead of a contact (vtp.control, the avoid
                task's proximity term). Validation and test log its RMSE in m ({stage}/rmse_next_object_distance).
            lr: the AdamW learning rate.
            weight_decay: AdamW's weight decay.
            lr_warmup_epochs: epochs of linear warm-up of the learning rate (the cosine schedule).
            lr_min_ratio: the cosine schedule's last learning rate, as a fraction of `lr`.
            keyed_noise: draw each training sample's latent noise and modality dropout from its (episode, step),
                the global step and the run's seed (vtp.model.noise) instead of torch's generator: a DDP fit with
                half the batch per rank then computes what one process does with the whole batch. Needs the batch's
                ``episode`` and ``step`` (every vtp data module gives them). The augmentations (``image_shift``,
                ``mirror``) still draw from torch's generator.
            layout: the robot's (vtp.core.layout.Layout.to_json), which sizes the network and stays in its checkpoints;
                `vtp fit` fills it from the data (in Python: ``layout=datamodule.layout.to_json()``). None: our finger's.
                The ranges it declares for a channel (a touch sensor's force >= 0) keep the predictions in them
                (vtp.model.cvae.in_range); the loss reads the decoders' own outputs.
            lr_schedule: "cosine": linear warm-up over `lr_warmup_epochs`, then cosine decay, epoch by epoch, to
                `lr * lr_min_ratio` in the last of `trainer.max_epochs`; "constant": `lr` throughout. (Per epoch, not
                per step: a step schedule needs the epoch's length before the fit starts, and asking Lightning for
                it builds the train loader before a resumed run restores its epoch, which then replayed one.)
        """
        super().__init__()
        self.save_hyperparameters()
        robot = layout_of_hparams(self.hparams)
        for name, (value, reason) in settle_auto(self.hparams, robot).items():
            self.hparams[name] = value  # what the checkpoint keeps: the number
            if reason is not None:
                rank_zero_info(f"{AUTO_SETTINGS[name]}: {reason}")
        contact_weight, distance_weight, mirror = (self.hparams[k] for k in AUTO_SETTINGS)  # numbers now
        if beta < 0 or free_bits < 0 or kl_warmup_steps < 0:
            raise ValueError(f"beta, free_bits and kl_warmup_steps must be >= 0, got {beta}, {free_bits}, {kl_warmup_steps}")
        if image_shift < 0:
            raise ValueError(f"image_shift must be >= 0 pixels, got {image_shift}")
        if not 0 <= mirror <= 1:
            raise ValueError(f"mirror is a probability, in [0, 1]; got {mirror}")
        if not lr > 0 or weight_decay < 0 or lr_warmup_epochs < 0 or not 0 <= lr_min_ratio <= 1:
            raise ValueError(f"need lr > 0, weight_decay >= 0, lr_warmup_epochs >= 0 and 0 <= lr_min_ratio <= 1; got "
                             f"{lr}, {weight_decay}, {lr_warmup_epochs}, {lr_min_ratio}")
        self.heads = Heads(contact_weight, distance_weight, variance_weight, next_distance_weight).check(outputs, robot)
        self.dropout = modality_dropouts(modality_dropout or {}, inputs)
        self.absent = with_followers(absent_inputs or [], inputs)
        if untrained := sorted(set(self.absent) - set(self.dropout)):
            raise ValueError(f"absent_inputs {untrained} need a model trained with modality_dropout for them")
        self.model = build_cvae(self.hparams)
        self.layout = self.model.layout
        # batch keys beyond the inputs' and outputs' (vtp.data.datamodule reads them): the distance heads' targets
        self.extra_batch_keys = self.heads.extra_batch_keys
        self.inputs, self.outputs = self.model.inputs, self.model.outputs
        weights = dict(loss_weights or {})
        if unknown := sorted(set(weights) - set(self.outputs)):
            raise ValueError(f"loss_weights for {unknown}, which are not outputs; outputs: {self.outputs}")
        self.loss_weights = {m: float(weights.get(m, 1.0)) for m in self.outputs}

        self.stats = Statistics(self.layout)  # identity until setup() copies the data module's statistics
        self.register_load_state_dict_pre_hook(rename_old_keys)

        self.metrics = FitMetrics(self.outputs, self.layout)
        self.noise = TrainingNoise(keyed_noise, latent_dim)

    # --- normalisation -------------------------------------------------------------------------------------

    def normalization(self) -> Normalization:
        """The statistics held in the buffers, to de-normalise predictions into physical units.

        Returns:
            The dataset's normalisation (the identity before the first [`setup`][vtp.model.module.PerceptionModule.setup]).
        """
        return self.stats.normalization()

    def set_normalization(self, norm: Normalization) -> None:
        """Hold a dataset's statistics in the buffers (what `setup` does with the data module's).

        Args:
            norm: the statistics to standardise and de-normalise with.
        """
        self.stats.load(norm)

    def setup(self, stage: str) -> None:
        """Lightning's hook before a stage: check that the data module's robot and scene suit this model, and hold
        its statistics.

        Args:
            stage: Lightning's stage (fit, validate, test, predict).

        Raises:
            ValueError: data of another robot than the network is sized for, or mirror images asked of data
                whose scene is not mirror-symmetric.
            TypeError: a data module whose ``normalization`` is not a vtp Normalization.
        """
        datamodule = getattr(self.trainer, "datamodule", None)
        self._check_layout(getattr(datamodule, "layout", None), getattr(datamodule, "root", "the data"))
        self._check_symmetry(getattr(datamodule, "manifest", None), getattr(datamodule, "root", "the data"))
        norm = getattr(datamodule, "normalization", None)
        if norm is None:
            return
        if not isinstance(norm, Normalization):
            raise TypeError(f"datamodule.normalization must be a vtp.data.normalization.Normalization, got {type(norm)}")
        if self.stats.load(norm):
            rank_zero_warn(f"{stage}: the data module's statistics differ from those this model holds (a checkpoint "
                           "trained on another dataset?); using the data module's, as they standardise the batches.")

    def _check_layout(self, data: Layout | None, root) -> None:
        """Refuse data of another robot than the one this network is sized for, in one line."""
        used = [*self.inputs, *self.outputs, *(["force"] if self.heads.any else [])]
        if data is not None and (differences := self.layout.differences(data, used)):
            raise ValueError(f"this model is built for {self.layout.describe()}, and {root} holds {data.describe()} "
                             f"({'; '.join(differences)}): build it with layout=datamodule.layout.to_json()")

    def _check_symmetry(self, manifest: Mapping | None, root) -> None:
        if self.hparams.mirror and manifest is not None:
            require_symmetric(manifest, root, f"mirror {self.hparams.mirror}", hint=MIRROR_FIX,
                              key="model.init_args.mirror")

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

    def _update_metrics(self, stage: str, batch: Mapping[str, Tensor], out: CVAEOutput) -> dict[str, tuple[Tensor, Tensor]]:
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
