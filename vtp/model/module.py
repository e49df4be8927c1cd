"""PerceptionModule: trains PerceptionCVAE on the ELBO and reports errors in physical units.

Batches hold standardised tensors (see vtp.data.normalization); the module keeps the dataset statistics
as buffers, so a checkpoint can de-normalise on its own. Validation, test and predict use the mean latent.
Validation and test also score the force prediction by contact regime and as a contact detector
(vtp.model.contact_metrics: {stage}/force_rmse_onset, {stage}/contact_auroc_onset, ...).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping
from typing import Any, Literal

import lightning.pytorch as L
import torch
import torch.nn.functional as F
from lightning.pytorch.utilities import rank_zero_warn
from torch import Tensor, nn
from torchmetrics import Metric
from torchmetrics.regression import MeanSquaredError

from vtp.core.schema import FORCE_NAMES, PROPRIO_NAMES
from vtp.data.datamodule import NEXT_STEP_KEYS
from vtp.data.mirror import require_symmetric
from vtp.data.normalization import Normalization
from vtp.data.stats import CONTACT_THRESHOLD_N
from vtp.model.augment import mirror_batch, random_shift
from vtp.model.contact_metrics import ContactMetrics
from vtp.model.cvae import DEFAULTS, TARGET_KEYS, CVAEOutput, PerceptionCVAE, take
from vtp.model.dropout import FOLLOWS, modality_dropouts, with_followers
from vtp.model.statistics import Statistics, rename_old_keys

STAGES = ("train", "val", "test")
EVAL_STAGES = ("val", "test")
CHANNEL_NAMES = {"proprio": PROPRIO_NAMES, "force": FORCE_NAMES, "flow": ["dx", "dy"]}


class PerChannelRMSE(Metric):
    """RMSE of each channel (dim 1), pooled over the batch and any spatial dims."""

    full_state_update = False

    def __init__(self, channels: int):
        super().__init__()
        self.add_state("sse", torch.zeros(channels), dist_reduce_fx="sum")
        self.add_state("count", torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")

    def update(self, preds: Tensor, target: Tensor) -> None:
        err = (preds - target).transpose(0, 1).reshape(preds.shape[1], -1)
        self.sse += err.float().square().sum(dim=1)
        self.count += err.shape[1]

    def compute(self) -> Tensor:
        return (self.sse / self.count).sqrt()


class PerceptionModule(L.LightningModule):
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
        mirror: float = 0.0,
        contact_weight: float = 0.0,
        distance_weight: float = 0.0,
        variance_weight: float = 0.0,
        next_distance_weight: float = 0.0,
    ):
        """
        Args:
            residual: predict an output that is also an input (proprioception) as a change of its state at t,
                s_t+1 = s_t + decoder(c); False decodes s_t+1 directly, as the paper's model does.
            beta: weight of the KL term, reached after `kl_warmup_steps` of linear ramp from 0 (training only;
                val/test losses use `beta` itself so that they compare across epochs).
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
                hold); 0: off. Refused for data whose scene is not mirror-symmetric.
            contact_weight: weight of the contact head's loss, the binary cross-entropy of each link's contact at t+1
                (force above the contact threshold, vtp.data.stats); 0: no head. With the head, the contact metrics
                (onset AUROC, ...) score its probabilities, not the predicted force.
            distance_weight: weight of the distance head's loss, the MSE of each link's distance to the nearest box at
                t (object_distance.npy, schema-2 data, over its 0.1 m clip) decoded from the encoded latent; 0: no
                head. A training target only, never an input: it asks the encoded state to hold where the boxes
                are. Validation and test log its RMSE in m ({stage}/rmse_object_distance).
            variance_weight: weight of the variance head's loss, the Gaussian negative log-likelihood of each link's
                next-force error (the force prediction's, held fixed) under the head's variance; 0: no head. The head
                reads the conditioned latent detached, so the model and its force predictions are what they would be
                without it: it only learns how far off they are, state by state and action by action (the
                aleatoric variance of PETS, Chua et al. 2018), for a planner that scores the expected cost.
            next_distance_weight: weight of the next-distance head's loss, the MSE of each link's distance to the
                nearest box at t+1 (the episode's next object_distance.npy; needs ``in_memory`` data) decoded from the
                conditioned latent; 0: no head. A planner scores it ahead of a contact (vtp.control, the avoid
                task's proximity term). Validation and test log its RMSE in m ({stage}/rmse_next_object_distance).
            lr_schedule: "cosine": linear warm-up over `lr_warmup_epochs`, then cosine decay, epoch by epoch, to
                `lr * lr_min_ratio` in the last of `trainer.max_epochs`; "constant": `lr` throughout. (Per epoch, not
                per step: a step schedule needs the epoch's length before the fit starts, and asking Lightning for
                it builds the train loader before a resumed run restores its epoch, which then replayed one.)
        """
        super().__init__()
        self.save_hyperparameters()
        if beta < 0 or free_bits < 0 or kl_warmup_steps < 0:
            raise ValueError(f"beta, free_bits and kl_warmup_steps must be >= 0, got {beta}, {free_bits}, {kl_warmup_steps}")
        if image_shift < 0:
            raise ValueError(f"image_shift must be >= 0 pixels, got {image_shift}")
        if not 0 <= mirror <= 1:
            raise ValueError(f"mirror is a probability, in [0, 1]; got {mirror}")
        if not lr > 0 or weight_decay < 0 or lr_warmup_epochs < 0 or not 0 <= lr_min_ratio <= 1:
            raise ValueError(f"need lr > 0, weight_decay >= 0, lr_warmup_epochs >= 0 and 0 <= lr_min_ratio <= 1; got "
                             f"{lr}, {weight_decay}, {lr_warmup_epochs}, {lr_min_ratio}")
        if contact_weight < 0 or (contact_weight > 0 and "force" not in outputs):
            raise ValueError(f"contact_weight must be >= 0, and > 0 only with force among the outputs; got {contact_weight} "
                             f"with outputs {list(outputs)}")
        for name, weight in (("distance_weight", distance_weight), ("next_distance_weight", next_distance_weight)):
            if weight < 0:
                raise ValueError(f"{name} must be >= 0, got {weight}")
        if variance_weight < 0 or (variance_weight > 0 and "force" not in outputs):
            raise ValueError(f"variance_weight must be >= 0, and > 0 only with force among the outputs; got "
                             f"{variance_weight} with outputs {list(outputs)}")
        self.dropout = modality_dropouts(modality_dropout or {}, inputs)
        self.absent = with_followers(absent_inputs or [], inputs)
        if untrained := sorted(set(self.absent) - set(self.dropout)):
            raise ValueError(f"absent_inputs {untrained} need a model trained with modality_dropout for them")
        self.model = PerceptionCVAE(
            inputs, outputs, latent_dim, code_dim, hidden_dim, depth, tuple(cnn_channels), logvar_min, logvar_max,
            residual, droppable=tuple(self.dropout), contact_head=contact_weight > 0, distance_head=distance_weight > 0,
            variance_head=variance_weight > 0, next_distance_head=next_distance_weight > 0,
        )
        # batch keys beyond the inputs' and outputs' (vtp.data.datamodule reads them): the distance heads' targets
        self.extra_batch_keys = [key for key, weight in (("object_distance", distance_weight),
                                                         ("next_object_distance", next_distance_weight)) if weight > 0]
        self.inputs, self.outputs = self.model.inputs, self.model.outputs
        weights = dict(loss_weights or {})
        if unknown := sorted(set(weights) - set(self.outputs)):
            raise ValueError(f"loss_weights for {unknown}, which are not outputs; outputs: {self.outputs}")
        self.loss_weights = {m: float(weights.get(m, 1.0)) for m in self.outputs}

        self.stats = Statistics()  # identity until setup() copies the data module's statistics
        self.register_load_state_dict_pre_hook(rename_old_keys)

        self.rmse = self._per_stage("rmse", STAGES, lambda m: MeanSquaredError(squared=False))
        self.distance_rmse = nn.ModuleDict({stage: MeanSquaredError(squared=False) for stage in EVAL_STAGES})
        self.next_distance_rmse = nn.ModuleDict({stage: MeanSquaredError(squared=False) for stage in EVAL_STAGES})
        self.baseline_rmse = self._per_stage("baseline_rmse", EVAL_STAGES, lambda m: MeanSquaredError(squared=False))
        self.channel_rmse = self._per_stage("channel_rmse", EVAL_STAGES, lambda m: PerChannelRMSE(len(CHANNEL_NAMES[m])))
        self.per_channel_rmse: dict[str, dict[str, list[float]]] = {}  # stage -> modality -> RMSE per channel
        self.contact: dict[str, ContactMetrics] = {}  # stage -> regime RMSE and contact prediction (force output)
        if "force" in self.outputs:
            for stage in EVAL_STAGES:
                self.contact[stage] = ContactMetrics()
                setattr(self, f"{stage}_contact", self.contact[stage])

    def _per_stage(self, name: str, stages: tuple[str, ...], make: Callable[[str], Metric]) -> dict[str, nn.ModuleDict]:
        """{stage: {modality: metric}}, each stage's ModuleDict registered as `{stage}_{name}`.

        A plain dict on top because nn.ModuleDict cannot hold the key "train" (it clashes with Module.train).
        """
        per_stage = {}
        for stage in stages:
            per_stage[stage] = nn.ModuleDict({m: make(m) for m in self.outputs})
            setattr(self, f"{stage}_{name}", per_stage[stage])
        return per_stage

    # --- normalisation -------------------------------------------------------------------------------------

    def normalization(self) -> Normalization:
        """The statistics held in the buffers, to de-normalise predictions into physical units."""
        return self.stats.normalization()

    def set_normalization(self, norm: Normalization) -> None:
        self.stats.load(norm)

    def setup(self, stage: str) -> None:
        datamodule = getattr(self.trainer, "datamodule", None)
        self._check_symmetry(getattr(datamodule, "manifest", None), getattr(datamodule, "root", "the data"))
        norm = getattr(datamodule, "normalization", None)
        if norm is None:
            return
        if not isinstance(norm, Normalization):
            raise TypeError(f"datamodule.normalization must be a vtp.data.normalization.Normalization, got {type(norm)}")
        if self.stats.load(norm):
            rank_zero_warn(
                f"{stage}: the data module's statistics differ from those this model holds (a checkpoint trained on "
                "another dataset?); using the data module's, as they standardise the batches."
            )

    def _check_symmetry(self, manifest: Mapping | None, root) -> None:
        if self.hparams.mirror and manifest is not None:
            require_symmetric(manifest, root, f"mirror {self.hparams.mirror}",
                              hint=". Train with --model.init_args.mirror 0", key="model.init_args.mirror")

    # --- loss ----------------------------------------------------------------------------------------------

    def forward(self, batch: Mapping[str, Tensor], sample: bool = False) -> CVAEOutput:
        return self.model(batch, sample=sample)

    def beta_at(self, step: int) -> float:
        warmup = self.hparams.kl_warmup_steps
        return self.hparams.beta * (min(1.0, step / warmup) if warmup > 0 else 1.0)

    def augment(self, batch: Mapping[str, Tensor]) -> Mapping[str, Tensor]:
        """A training batch as the loss sees it: mirror images (``mirror``, inputs and targets together), then
        shifted camera images (``image_shift``, the input only)."""
        if self.hparams.mirror:
            batch = mirror_batch(batch, self.normalization(), self.hparams.mirror)
        if self.hparams.image_shift and "vision" in batch:
            batch = {**batch, "vision": random_shift(batch["vision"], self.hparams.image_shift)}
        return batch

    def _run(self, batch: Mapping[str, Tensor], train: bool) -> CVAEOutput:
        """The model on a batch: training samples z and drops inputs (modality_dropout); the other stages use
        the mean latent, without the absent_inputs."""
        if train:
            n = len(take(batch, "action"))
            absent = {m: torch.rand(n, device=self.device) < p for m, p in self.dropout.items() if p > 0}
            for m, sensor in FOLLOWS.items():
                if sensor in absent and m in self.dropout:
                    absent[m] = absent[m] | absent[sensor] if m in absent else absent[sensor]
            return self.model(batch, sample=True, absent=absent or None)
        if self.absent:
            batch = {k: v for k, v in batch.items() if k not in self.absent}
        return self.model(batch, sample=False)

    def compute_loss(self, batch: Mapping[str, Tensor], stage: str) -> tuple[Tensor, dict[str, Tensor], CVAEOutput]:
        """ELBO in standardised space: sum_m w_m MSE_m + beta KL; training samples z, other stages use the mean."""
        out = self._run(batch, train=stage == "train")
        terms = {f"recon_{m}": F.mse_loss(p, take(batch, TARGET_KEYS[m])) for m, p in out.predictions.items()}
        kl_per_dim = 0.5 * (out.mu.square() + out.logvar.exp() - 1.0 - out.logvar)  # KL(N(mu, sigma) || N(0, 1))
        terms["kl"] = kl_per_dim.sum(dim=-1).mean()
        free_bits = self.hparams.free_bits
        kl_loss = kl_per_dim.mean(dim=0).clamp_min(free_bits).sum() if free_bits > 0 else terms["kl"]
        beta = self.beta_at(self.global_step) if stage == "train" else self.hparams.beta
        loss = sum(w * terms[f"recon_{m}"] for m, w in self.loss_weights.items() if m in out.predictions) + beta * kl_loss
        if out.contact is not None:
            terms["contact_bce"] = F.binary_cross_entropy_with_logits(out.contact, self._contact_target(batch))
            loss = loss + self.hparams.contact_weight * terms["contact_bce"]
        if out.distance is not None:
            if "object_distance" not in batch:
                raise KeyError("distance_weight > 0 needs each link's distance to the nearest box, object_distance.npy, "
                               f"which schema-2 data hold; this batch has {sorted(batch)}")
            terms["distance_mse"] = F.mse_loss(out.distance, batch["object_distance"])
            loss = loss + self.hparams.distance_weight * terms["distance_mse"]
        if out.next_distance is not None:
            if "next_object_distance" not in batch:
                raise KeyError("next_distance_weight > 0 needs each link's distance to the nearest box at t+1, "
                               f"next_object_distance (in_memory schema-2 data); this batch has {sorted(batch)}")
            target = batch["next_object_distance"]
            known = torch.isfinite(target)  # NaN at an episode's last step, which has no next one
            error = torch.where(known, out.next_distance - target.nan_to_num(), torch.zeros_like(target))
            terms["next_distance_mse"] = error.square().sum() / known.sum().clamp_min(1)
            loss = loss + self.hparams.next_distance_weight * terms["next_distance_mse"]
        if out.force_logvar is not None and "force" in out.predictions:
            error = out.predictions["force"].detach() - take(batch, TARGET_KEYS["force"])
            terms["force_nll"] = 0.5 * (out.force_logvar + error.square() * torch.exp(-out.force_logvar)).mean()
            loss = loss + self.hparams.variance_weight * terms["force_nll"]
        self._check_finite(stage, batch, {"loss": loss, **terms})
        return loss, terms, out

    def _contact_target(self, batch: Mapping[str, Tensor]) -> Tensor:
        """1.0 where a link's force at t+1 is above the contact threshold, else 0.0 [B, links]."""
        return (self.normalization().denormalize("force", take(batch, "next_force")) > CONTACT_THRESHOLD_N).float()

    def _check_finite(self, stage: str, batch: Mapping[str, Tensor], terms: dict[str, Tensor]) -> None:
        if torch.isfinite(torch.stack([t.detach() for t in terms.values()])).all():
            return
        bad = ", ".join(f"{k}={t.item()}" for k, t in terms.items() if not torch.isfinite(t))
        bad_keys = [k for k, v in batch.items() if torch.is_tensor(v) and v.is_floating_point() and not torch.isfinite(v).all()
                    and k not in NEXT_STEP_KEYS]  # NaN by design at an episode's last step
        hint = f"non-finite values in batch keys {bad_keys}" if bad_keys else "the batch is finite: diverging? lower lr"
        raise FloatingPointError(f"non-finite loss term(s) in {stage} at global step {self.global_step}: {bad} ({hint})")

    # --- steps ---------------------------------------------------------------------------------------------

    def _log_step(self, stage: str, batch: Mapping[str, Tensor], loss: Tensor, terms: dict[str, Tensor]) -> None:
        n, sync = len(take(batch, "action")), stage != "train"
        self.log(f"{stage}/loss", loss, batch_size=n, prog_bar=True, sync_dist=sync)
        self.log_dict({f"{stage}/{k}": v for k, v in terms.items()}, batch_size=n, sync_dist=sync)

    def _update_metrics(self, stage: str, batch: Mapping[str, Tensor], out: CVAEOutput) -> dict[str, tuple[Tensor, Tensor]]:
        """Update the physical-unit metrics; returns {modality: (true, predicted)} in physical units."""
        norm, n, physical = self.normalization(), len(take(batch, "action")), {}
        for m in out.predictions:
            pred = norm.denormalize(m, out.predictions[m].detach())
            true = norm.denormalize(m, take(batch, TARGET_KEYS[m]))
            physical[m] = (true, pred)
            self.rmse[stage][m].update(pred, true)
            self.log(f"{stage}/rmse_{m}", self.rmse[stage][m], on_step=False, on_epoch=True, batch_size=n)
            if stage not in EVAL_STAGES:
                continue
            self.channel_rmse[stage][m].update(pred, true)
            # persistence baseline: s_t+1 = s_t, and no motion for flow
            baseline = torch.zeros_like(true) if m == "flow" else norm.denormalize(m, take(batch, m))
            self.baseline_rmse[stage][m].update(baseline, true)
            self.log(f"{stage}/baseline_rmse_{m}", self.baseline_rmse[stage][m], on_step=False, on_epoch=True, batch_size=n)
            if m == "force" and out.force_logvar is not None:  # calibrated: 1 (the squared error in predicted variances)
                z2 = (out.predictions[m].detach() - take(batch, TARGET_KEYS[m])).square() * torch.exp(-out.force_logvar.detach())
                self.log(f"{stage}/force_error_z2", z2.mean(), on_step=False, on_epoch=True, batch_size=n)
            if m == "force":  # the object's part of the force, where the data has it (schema 2)
                partner = [norm.denormalize("force", batch[k]) if k in batch else None
                           for k in ("object_force", "next_object_force")]
                scored = {}
                if out.contact is not None:  # the head's probabilities, in place of the predicted force
                    probability = torch.sigmoid(out.contact.detach())
                    scored = {"score": probability.amax(-1), "predicted": (probability > 0.5).any(-1)}
                self.contact[stage].update(pred, baseline, true, *partner, **scored)
        return physical

    def _update_distance(self, stage: str, batch: Mapping[str, Tensor], out: CVAEOutput) -> None:
        if stage not in EVAL_STAGES:
            return
        norm = self.normalization()
        for key, predicted, metric in (("object_distance", out.distance, self.distance_rmse),
                                       ("next_object_distance", out.next_distance, self.next_distance_rmse)):
            if predicted is None:
                continue
            known = torch.isfinite(batch[key])
            metric[stage].update(norm.denormalize("distance", predicted.detach())[known],
                                 norm.denormalize("distance", batch[key])[known])
            self.log(f"{stage}/rmse_{key}", metric[stage], on_step=False, on_epoch=True, batch_size=len(batch[key]))

    def _logs_this_step(self, batch_idx: int) -> bool:
        """Whether this training step logs: the steps Lightning writes (every `log_every_n_steps`) and each
        epoch's first. A `self.log` call costs ~1 ms on a CPU, and the train RMSE update ~2 ms: more than a
        proprioception model's whole step; so `train/*` are sampled on those steps (the epoch's train RMSE too)."""
        every = self.trainer.log_every_n_steps if self._trainer is not None else 1
        return batch_idx == 0 or (self.global_step + 1) % max(every, 1) == 0

    def training_step(self, batch: Mapping[str, Tensor], batch_idx: int) -> Tensor:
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
        self._update_distance(stage, batch, out)
        return self._update_metrics(stage, batch, out)

    def validation_step(self, batch: Mapping[str, Tensor], batch_idx: int, dataloader_idx: int = 0) -> dict:
        """{modality: (true, predicted)} in physical units, for callbacks (vtp.training.figures.PredictionFigures)."""
        return self._eval_step("val", batch)

    def test_step(self, batch: Mapping[str, Tensor], batch_idx: int, dataloader_idx: int = 0) -> None:
        self._eval_step("test", batch)

    def predict_step(self, batch: Mapping[str, Tensor], batch_idx: int, dataloader_idx: int = 0) -> dict[str, Tensor]:
        """Physical-unit predictions per output modality, plus the "encoded" (mu) and "conditioned" latents."""
        out = self._run(batch, train=False)
        norm = self.normalization()
        result = {m: norm.denormalize(m, p) for m, p in out.predictions.items()}
        result.update(encoded=out.mu, conditioned=out.c)
        if out.contact is not None:
            result["contact"] = torch.sigmoid(out.contact)
        if out.force_logvar is not None:  # the variance head's standard deviation of the force error, in N
            result["force_std"] = norm.std_from_logvar("force", out.force_logvar)
        if out.next_distance is not None:  # the next-distance head's, in m
            result["next_object_distance"] = norm.distance_m(out.next_distance)
        result.update({k: batch[k] for k in ("episode", "step") if k in batch})
        return result

    # --- epoch ends ----------------------------------------------------------------------------------------

    def _log_per_channel(self, stage: str) -> None:
        self.per_channel_rmse[stage] = {}
        for m, metric in self.channel_rmse[stage].items():
            if metric.update_count == 0:
                continue
            values = metric.compute().tolist()
            metric.reset()
            self.per_channel_rmse[stage][m] = values
            self.log_dict({f"{stage}/rmse_{m}/{name}": v for name, v in zip(CHANNEL_NAMES[m], values)})

    def _log_contact(self, stage: str) -> None:
        metric = self.contact.get(stage)
        if metric is None or metric.update_count == 0:
            return
        values = metric.compute()
        metric.reset()
        self.log_dict({f"{stage}/{k}": v for k, v in values.items()})

    def on_validation_epoch_end(self) -> None:
        self._log_per_channel("val")
        self._log_contact("val")
        for m, metric in self.rmse["val"].items():
            if metric.update_count > 0:
                self.log(f"hp/val_rmse_{m}", metric.compute())

    def on_test_epoch_end(self) -> None:
        self._log_per_channel("test")
        self._log_contact("test")

    def configure_optimizers(self) -> Any:
        # fused: one kernel for all parameters instead of a Python loop over ~50 tensors (3 ms a step on a CPU)
        optimizer = torch.optim.AdamW(self.parameters(), lr=self.hparams.lr, weight_decay=self.hparams.weight_decay,
                                      fused=True)
        epochs = self.trainer.max_epochs
        if self.hparams.lr_schedule == "constant":
            return optimizer
        if epochs is None or epochs < 1:  # a fit bounded by max_steps or time only
            rank_zero_warn("lr_schedule 'cosine' decays over trainer.max_epochs, which is not set: constant lr")
            return optimizer
        factor = functools.partial(warmup_cosine, warmup=self.hparams.lr_warmup_epochs, last=epochs - 1,
                                   floor=self.hparams.lr_min_ratio)
        scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "epoch"}}


def warmup_cosine(epoch: int, warmup: int, last: int, floor: float) -> float:
    """The learning-rate factor of ``epoch``: linear up to 1 over ``warmup`` epochs, then cosine down to ``floor``
    in epoch ``last``."""
    if epoch < warmup:
        return (epoch + 1) / (warmup + 1)
    progress = min(1.0, (epoch - warmup) / max(1, last - warmup))
    return floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * progress))
