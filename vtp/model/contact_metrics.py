"""Contact-aware metrics of a next-force prediction, in N: the same code for the model and the baselines.

Contact: a sample is "in contact" at t when any sensor's normal force (a link's, for our finger) exceeds
CONTACT_THRESHOLD_N (vtp.data.stats, 0.01 N; dataset.json's contact_share compares the sensors' sum with it
instead, which counts nearly the same samples); a predicted contact at t+1 is any sensor's *predicted* force
above it.
The transition (t -> t+1) puts every sample in one regime:

    free        no contact at t, none at t+1
    sustained   contact at t and at t+1
    onset       none at t, contact at t+1      (the hard case: a touch to foresee)
    release     contact at t, none at t+1

Where the data split the force by contact partner (``object_force``/``next_object_force``, as our simulator
records them; the ground's part is the rest) the samples in contact at t+1 also split by partner: ``object``
(some sensor's object force above the threshold at t+1) and ``ground`` (in contact at t+1, with the ground
only); ``object_onset`` is no object contact at t and some at t+1.

Metric names (each stage prefixes its own, e.g. ``test/force_rmse_onset``):

    force_rmse_{regime}          RMSE of next_force over all sensors of the regime's samples (N)
    n_{regime}                   how many samples the regime holds
    contact_{precision,recall,f1,auroc}          contact at t+1, all samples
    contact_{precision,recall,f1,auroc}_onset    the same on the samples free of contact at t

AUROC ranks the samples by a score (the predicted max link force, or a classifier's probability); it is
absent when the subset holds one class only. Precision, recall and F1 are 0 where their denominator is 0
(scikit-learn's zero_division=0). A regime without samples has no RMSE. Every state is a sum (or, for
AUROC, a concatenation), so the values are exact over any number of batches and DDP ranks.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from torch import Tensor
from torchmetrics import Metric
from torchmetrics.functional.classification import binary_auroc
from torchmetrics.utilities import dim_zero_cat

from vtp.core.schema import CONTACT_THRESHOLD_N

REGIMES = ("free", "sustained", "onset", "release")
PARTNER_REGIMES = ("object", "ground", "object_onset")
SUBSETS = ("all", "onset")  # contact prediction: every sample, and those free of contact at t
CONTACT_SCORES = ("precision", "recall", "f1", "auroc")


def in_contact(force, threshold: float = CONTACT_THRESHOLD_N):
    """[..., links] force -> [...] bool: some link's force above ``threshold`` (numpy or torch alike)."""
    return (force > threshold).any(-1)


def regime_masks(force, next_force, object_force=None, next_object_force=None,
                 threshold: float = CONTACT_THRESHOLD_N) -> dict:
    """Boolean sample masks (numpy or torch, as given) of each regime; the partner ones with object force.

    free/sustained/onset/release partition the samples; object and ground partition those in contact at t+1.
    """
    now, nxt = in_contact(force, threshold), in_contact(next_force, threshold)
    masks = {"free": ~now & ~nxt, "sustained": now & nxt, "onset": ~now & nxt, "release": now & ~nxt}
    if object_force is not None and next_object_force is not None:
        obj_now, obj_next = in_contact(object_force, threshold), in_contact(next_object_force, threshold)
        masks.update(object=obj_next, ground=nxt & ~obj_next, object_onset=~obj_now & obj_next)
    return masks


def _ranked(score: Tensor) -> Tensor:
    """A strictly increasing map of any real score into [0, 1) in float64: torchmetrics takes scores outside
    [0, 1] for logits and squashes them with a sigmoid, which saturates (ties) for forces above ~37 N."""
    x = score.double()
    return 0.5 + 0.5 * x / (1.0 + x.abs())


class RegimeRMSE(Metric):
    """RMSE of the force prediction over the samples of each named mask (sse and counts summed)."""

    full_state_update = False

    def __init__(self, names: tuple[str, ...] = REGIMES + PARTNER_REGIMES):
        super().__init__()
        self.names = tuple(names)
        self.add_state("sse", torch.zeros(len(self.names), dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("elements", torch.zeros(len(self.names), dtype=torch.long), dist_reduce_fx="sum")
        self.add_state("samples", torch.zeros(len(self.names), dtype=torch.long), dist_reduce_fx="sum")
        self.add_state("seen", torch.zeros(len(self.names), dtype=torch.long), dist_reduce_fx="sum")

    def update(self, pred: Tensor, target: Tensor, masks: Mapping[str, Tensor]) -> None:
        per_sample = (pred.double() - target.double()).square().reshape(len(target), -1)
        for i, name in enumerate(self.names):
            if name not in masks:
                continue
            mask = masks[name].to(per_sample.device)
            n = mask.sum()
            self.sse[i] += torch.where(mask, per_sample.sum(1), 0.0).sum()
            self.elements[i] += n * per_sample.shape[1]
            self.samples[i] += n
            self.seen[i] += 1

    def compute(self) -> dict[str, Tensor]:
        """``force_rmse_{name}`` (regimes with samples) and ``n_{name}`` (regimes the batches had data for)."""
        out = {}
        for i, name in enumerate(self.names):
            if self.seen[i] == 0:
                continue
            out[f"n_{name}"] = self.samples[i].double()
            if self.elements[i] > 0:
                out[f"force_rmse_{name}"] = (self.sse[i] / self.elements[i]).sqrt()
        return out


class ContactPrediction(Metric):
    """Precision, recall, F1 and AUROC of contact at t+1, over every sample and over those free at t."""

    full_state_update = False

    def __init__(self):
        super().__init__()
        self.add_state("confusion", torch.zeros(len(SUBSETS), 4, dtype=torch.long), dist_reduce_fx="sum")  # tp fp fn tn
        self.add_state("scores", [], dist_reduce_fx="cat")
        self.add_state("targets", [], dist_reduce_fx="cat")
        self.add_state("free_at_t", [], dist_reduce_fx="cat")

    def update(self, score: Tensor, predicted: Tensor, target: Tensor, free_at_t: Tensor) -> None:
        """Per sample: a score (higher: contact more likely), the predicted and the true contact at t+1, and
        whether the sample is free of contact at t."""
        predicted, target, free_at_t = predicted.bool(), target.bool(), free_at_t.bool()
        for i, subset in enumerate((torch.ones_like(target), free_at_t)):
            p, t = predicted[subset], target[subset]
            counts = [(p & t).sum(), (p & ~t).sum(), (~p & t).sum(), (~p & ~t).sum()]
            self.confusion[i] += torch.stack(counts).to(self.confusion)
        self.scores.append(_ranked(score.detach()))
        self.targets.append(target.to(torch.uint8))  # not bool: gloo gathers no bool tensors across ranks
        self.free_at_t.append(free_at_t.to(torch.uint8))

    def compute(self) -> dict[str, Tensor]:
        if int(self.confusion[0].sum()) == 0:
            return {}
        out = {}
        scores, targets, free = (dim_zero_cat(s) for s in (self.scores, self.targets, self.free_at_t))
        targets, free = targets.bool(), free.bool()
        for i, subset in enumerate(SUBSETS):
            suffix = "" if subset == "all" else f"_{subset}"
            tp, fp, fn, _ = self.confusion[i].double()
            out[f"contact_precision{suffix}"] = tp / (tp + fp) if tp + fp > 0 else tp.new_zeros(())
            out[f"contact_recall{suffix}"] = tp / (tp + fn) if tp + fn > 0 else tp.new_zeros(())
            out[f"contact_f1{suffix}"] = 2 * tp / (2 * tp + fp + fn) if tp + fp + fn > 0 else tp.new_zeros(())
            keep = torch.ones_like(targets) if subset == "all" else free
            s, t = scores[keep], targets[keep]
            if 0 < int(t.sum()) < len(t):  # both classes present
                out[f"contact_auroc{suffix}"] = binary_auroc(s, t.long()).double()
        return out


class ContactMetrics(torch.nn.Module):
    """Regime RMSE and contact prediction of one stage, fed with physical-unit force (N)."""

    def __init__(self, threshold: float = CONTACT_THRESHOLD_N):
        super().__init__()
        self.threshold = threshold
        self.rmse = RegimeRMSE()
        self.contact = ContactPrediction()

    def update(self, pred_next_force: Tensor | None, force: Tensor, next_force: Tensor,
               object_force: Tensor | None = None, next_object_force: Tensor | None = None,
               score: Tensor | None = None, predicted: Tensor | None = None) -> None:
        """``pred_next_force`` [B, links] (None: contact prediction only, from ``score``/``predicted``); the
        contact score defaults to the predicted max link force and the predicted contact to score > threshold."""
        masks = regime_masks(force, next_force, object_force, next_object_force, self.threshold)
        if pred_next_force is not None:
            self.rmse.update(pred_next_force, next_force, masks)
            if score is None:
                score = pred_next_force.amax(-1)
            if predicted is None:
                predicted = in_contact(pred_next_force, self.threshold)
        if score is None or predicted is None:
            raise ValueError("contact prediction needs pred_next_force, or both score and predicted")
        self.contact.update(score, predicted, in_contact(next_force, self.threshold),
                            ~in_contact(force, self.threshold))

    @property
    def update_count(self) -> int:
        return self.contact.update_count

    def compute(self) -> dict[str, float]:
        values = {}
        if self.rmse.update_count:
            values.update(self.rmse.compute())
        if self.contact.update_count:
            values.update(self.contact.compute())
        return {k: float(v) for k, v in values.items()}

    def reset(self) -> None:
        self.rmse.reset()
        self.contact.reset()


def contact_metrics(force, next_force, pred_next_force=None, object_force=None, next_object_force=None,
                    score=None, predicted=None, threshold: float = CONTACT_THRESHOLD_N) -> dict[str, float]:
    """Every contact metric of whole arrays at once (numpy or torch, physical units): what the baselines use."""
    def tensor(x):
        return None if x is None else x if torch.is_tensor(x) else torch.from_numpy(np.array(x))  # a writable copy

    metrics = ContactMetrics(threshold)
    metrics.update(tensor(pred_next_force), tensor(force), tensor(next_force), tensor(object_force),
                   tensor(next_object_force), tensor(score), tensor(predicted))
    return metrics.compute()
