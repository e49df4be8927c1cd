"""The errors a fit reports, in physical units: per modality, per unit group and per channel, beside the
persistence baseline, by contact regime (vtp.model.contact_metrics), and the distance heads' RMSE.

An RMSE pools only channels of one unit. A modality whose units are the robot's (proprio: rad and m for our
finger, rad and rad/s for another) has one RMSE per unit group, ``rmse_proprio_rad``, ``rmse_proprio_rad_s``
(vtp.core.layout.UnitGroup); ``rmse_proprio`` beside them pools every channel, as it always has.

``FitMetrics`` holds every metric of every stage as torchmetrics objects, so that DDP all-reduces them;
the LightningModule calls ``FitMetrics.update`` on each batch and ``FitMetrics.epoch_end`` after a
validation or test pass.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor, nn
from torchmetrics import Metric
from torchmetrics.regression import MeanSquaredError

from vtp.core.layout import Layout, UnitGroup, unit_of_suffix
from vtp.core.modalities import MODALITIES, TARGET_KEYS, unit_groups
from vtp.data.normalization import Statistics
from vtp.model.contact_metrics import ContactMetrics
from vtp.model.cvae import CVAEOutput, take

STAGES = ("train", "val", "test")
EVAL_STAGES = ("val", "test")
DISTANCE_KEYS = ("object_distance", "next_object_distance")  # the distance heads' targets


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


def _rmse() -> MeanSquaredError:
    return MeanSquaredError(squared=False)


def unit_rmse_name(group: UnitGroup) -> str:
    """The name of a unit group's RMSE, without the stage: ``rmse_proprio_rad_s``."""
    return f"rmse_{group.modality}_{group.suffix}"


def unit_rmse_keys(keys: Iterable[str], modality: str = "proprio", prefix: str = "") -> list[tuple[str, str]]:
    """The unit-group RMSEs of ``modality`` among metric names ``keys``, in the order met: (key, unit) each.

    Args:
        keys: metric names (test_metrics.json's, baselines.json's).
        modality: the modality whose groups are wanted.
        prefix: the names' stage prefix (``test/``), or "" for none.
    """
    start, found = f"{prefix}rmse_{modality}_", {}
    for key in keys:
        unit = unit_of_suffix(key.removeprefix(start)) if key.startswith(start) else None
        if unit is not None:
            found.setdefault(key, unit)
    return list(found.items())


def rmse_by_unit(pred: np.ndarray, target: np.ndarray, modality: str, layout: Layout) -> dict[str, float]:
    """Each unit group's RMSE of whole arrays [N, channels] (physical units), named as FitMetrics names them:
    what the baselines report."""
    out = {}
    for group in unit_groups(modality, layout):
        channels = list(group.channels)
        err = np.asarray(pred, np.float64)[:, channels] - np.asarray(target, np.float64)[:, channels]
        out[unit_rmse_name(group)] = float(np.sqrt(np.mean(err ** 2)))
    return out


class FitMetrics(nn.Module):
    """Every stage's metrics of a model with output modalities ``outputs``, of a robot with ``layout``'s channels.

    (Plain dicts on top, each stage's ModuleDict registered as ``{stage}_{family}``: nn.ModuleDict cannot hold
    the key "train", which clashes with Module.train.)
    """

    def __init__(self, outputs: Sequence[str], layout: Layout):
        super().__init__()
        self.outputs = list(outputs)
        self.channel_names = {m: layout.channel_names(m) for m in self.outputs}
        self.groups = {m: unit_groups(m, layout) for m in self.outputs}  # the RMSEs of one unit each
        self.rmse = self._per_stage("rmse", STAGES, lambda m: _rmse())
        self.baseline_rmse = self._per_stage("baseline_rmse", EVAL_STAGES, lambda m: _rmse())
        self.group_rmse = self._per_group("group_rmse", STAGES)
        self.group_baseline_rmse = self._per_group("group_baseline_rmse", EVAL_STAGES)
        self.channel_rmse = self._per_stage("channel_rmse", EVAL_STAGES,
                                            lambda m: PerChannelRMSE(len(self.channel_names[m])))
        self.distance_rmse = nn.ModuleDict({stage: nn.ModuleDict({k: _rmse() for k in DISTANCE_KEYS})
                                            for stage in EVAL_STAGES})
        self.per_channel_rmse: dict[str, dict[str, list[float]]] = {}  # stage -> modality -> RMSE per channel
        self.contact: dict[str, ContactMetrics] = {}  # stage -> regime RMSE and contact prediction (force output)
        if any(MODALITIES[m].contact for m in self.outputs):
            for stage in EVAL_STAGES:
                self.contact[stage] = ContactMetrics()
                setattr(self, f"{stage}_contact", self.contact[stage])

    def _per_stage(self, name: str, stages: tuple[str, ...], make: Callable[[str], Metric]) -> dict[str, nn.ModuleDict]:
        per_stage = {}
        for stage in stages:
            per_stage[stage] = nn.ModuleDict({m: make(m) for m in self.outputs})
            setattr(self, f"{stage}_{name}", per_stage[stage])
        return per_stage

    def _per_group(self, name: str, stages: tuple[str, ...]) -> dict[str, nn.ModuleDict]:
        """Per stage, one RMSE per unit group of each output, keyed by its name less ``rmse_``."""
        per_stage = {}
        for stage in stages:
            per_stage[stage] = nn.ModuleDict({unit_rmse_name(g).removeprefix("rmse_"): _rmse()
                                              for m in self.outputs for g in self.groups[m]})
            setattr(self, f"{stage}_{name}", per_stage[stage])
        return per_stage

    def rmse_names(self) -> list[str]:
        """The names of every output's RMSE, without the stage: each modality's, then its unit groups'."""
        return [name for m in self.outputs for name in (f"rmse_{m}", *map(unit_rmse_name, self.groups[m]))]

    def _update_groups(self, stage: str, m: str, pred: Tensor, true: Tensor, baseline: Tensor | None,
                       log: Callable[..., None], n: int) -> None:
        for group in self.groups[m]:
            name, channels = unit_rmse_name(group), list(group.channels)
            metric = self.group_rmse[stage][name.removeprefix("rmse_")]
            metric.update(pred[:, channels], true[:, channels])
            log(f"{stage}/{name}", metric, on_step=False, on_epoch=True, batch_size=n)
            if baseline is not None:
                metric = self.group_baseline_rmse[stage][name.removeprefix("rmse_")]
                metric.update(baseline[:, channels], true[:, channels])
                log(f"{stage}/baseline_{name}", metric, on_step=False, on_epoch=True, batch_size=n)

    def update(self, stage: str, batch: Mapping[str, Tensor], out: CVAEOutput, norm: Statistics,
               log: Callable[..., None]) -> dict[str, tuple[Tensor, Tensor]]:
        """Update the stage's metrics with a batch and log them through ``log`` (LightningModule.log);
        returns {modality: (true, predicted)} in physical units."""
        n, physical = len(take(batch, "action")), {}
        for m in out.predictions:
            pred = norm.destandardize(m, out.predictions[m].detach()).contiguous()  # a channels-last network's too
            true = norm.destandardize(m, take(batch, TARGET_KEYS[m]))
            physical[m] = (true, pred)
            self.rmse[stage][m].update(pred, true)
            log(f"{stage}/rmse_{m}", self.rmse[stage][m], on_step=False, on_epoch=True, batch_size=n)
            if stage not in EVAL_STAGES:
                self._update_groups(stage, m, pred, true, None, log, n)
                continue
            self.channel_rmse[stage][m].update(pred, true)
            # persistence baseline: s_t+1 = s_t, and no motion for a modality of no state at t (flow)
            spec = MODALITIES[m]
            persistence = spec.persistence_key
            baseline = (torch.zeros_like(true) if persistence is None
                        else norm.destandardize(m, take(batch, persistence)))
            self.baseline_rmse[stage][m].update(baseline, true)
            self._update_groups(stage, m, pred, true, baseline, log, n)
            log(f"{stage}/baseline_rmse_{m}", self.baseline_rmse[stage][m], on_step=False, on_epoch=True, batch_size=n)
            if spec.contact and out.force_logvar is not None:  # calibrated: 1 (squared errors in predicted variances)
                error = out.predictions[m].detach() - take(batch, TARGET_KEYS[m])
                z2 = error.square() * torch.exp(-out.force_logvar.detach())
                log(f"{stage}/force_error_z2", z2.mean(), on_step=False, on_epoch=True, batch_size=n)
            if spec.contact:  # the object's part of the force, where the data split it by contact partner
                partner = [norm.destandardize(m, batch[k]) if k in batch else None for k in spec.partners]
                scored = {}
                if out.contact is not None:  # the head's probabilities, in place of the predicted force
                    probability = torch.sigmoid(out.contact.detach())
                    scored = {"score": probability.amax(-1), "predicted": (probability > 0.5).any(-1)}
                self.contact[stage].update(pred, baseline, true, *partner, **scored)
        if stage in EVAL_STAGES:
            self._update_distance(stage, batch, out, norm, log)
        return physical

    def _update_distance(self, stage: str, batch: Mapping[str, Tensor], out: CVAEOutput, norm: Statistics,
                         log: Callable[..., None]) -> None:
        for key, predicted in zip(DISTANCE_KEYS, (out.distance, out.next_distance)):
            if predicted is None:
                continue
            known = torch.isfinite(batch[key])
            metric = self.distance_rmse[stage][key]
            metric.update(norm.destandardize("distance", predicted.detach())[known],
                          norm.destandardize("distance", batch[key])[known])
            log(f"{stage}/rmse_{key}", metric, on_step=False, on_epoch=True, batch_size=len(batch[key]))

    def epoch_end(self, stage: str, log: Callable[..., None], log_dict: Callable[..., None]) -> None:
        """Log the stage's per-channel RMSE and contact metrics (and the hparams tab's ``hp/val_rmse_*``)."""
        self.per_channel_rmse[stage] = {}
        for m, metric in self.channel_rmse[stage].items():
            if metric.update_count == 0:
                continue
            values = metric.compute().tolist()
            metric.reset()
            self.per_channel_rmse[stage][m] = values
            log_dict({f"{stage}/rmse_{m}/{name}": v for name, v in zip(self.channel_names[m], values)})
        contact = self.contact.get(stage)
        if contact is not None and contact.update_count > 0:
            values = contact.compute()
            contact.reset()
            log_dict({f"{stage}/{k}": v for k, v in values.items()})
        if stage == "val":
            for name, metric in [*self.rmse["val"].items(), *self.group_rmse["val"].items()]:
                if metric.update_count > 0:
                    log(f"hp/val_rmse_{name}", metric.compute())
