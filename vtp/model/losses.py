"""The training loss: the ELBO in standardised units, then each head's term (vtp.model.heads)."""

from __future__ import annotations

from collections.abc import Mapping

import torch
import torch.nn.functional as F
from torch import Tensor

from vtp.core.modalities import NEXT_STEP_KEYS, TARGET_KEYS
from vtp.core.schema import CONTACT_THRESHOLD_N
from vtp.data.normalization import Statistics
from vtp.model.cvae import CVAEOutput, take
from vtp.model.heads import Heads


def elbo(out: CVAEOutput, batch: Mapping[str, Tensor], loss_weights: Mapping[str, float], beta: float,
         free_bits: float) -> tuple[Tensor, dict[str, Tensor]]:
    """sum_m w_m MSE_m + beta KL, and each term: ``recon_{m}`` and ``kl`` (the KL summed over the latent's
    dimensions; with ``free_bits``, a dimension's batch-mean KL below it is not penalised)."""
    terms = {f"recon_{m}": F.mse_loss(p, take(batch, TARGET_KEYS[m])) for m, p in out.predictions.items()}
    kl_per_dim = 0.5 * (out.mu.square() + out.logvar.exp() - 1.0 - out.logvar)  # KL(N(mu, sigma) || N(0, 1))
    terms["kl"] = kl_per_dim.sum(dim=-1).mean()
    kl_loss = kl_per_dim.mean(dim=0).clamp_min(free_bits).sum() if free_bits > 0 else terms["kl"]
    loss = sum(w * terms[f"recon_{m}"] for m, w in loss_weights.items() if m in out.predictions) + beta * kl_loss
    return loss, terms


def contact_target(batch: Mapping[str, Tensor], norm: Statistics) -> Tensor:
    """1.0 where a link's force at t+1 is above the contact threshold, else 0.0 [B, links]."""
    return (norm.destandardize("force", take(batch, "next_force")) > CONTACT_THRESHOLD_N).float()


def with_heads(loss: Tensor, terms: dict[str, Tensor], out: CVAEOutput, batch: Mapping[str, Tensor], heads: Heads,
               norm: Statistics) -> Tensor:
    """``loss`` plus each head's weighted term, which is added to ``terms`` (``contact_bce``, ``distance_mse``,
    ``next_distance_mse``, ``force_nll``)."""
    if out.contact is not None:
        terms["contact_bce"] = F.binary_cross_entropy_with_logits(out.contact, contact_target(batch, norm))
        loss = loss + heads.contact_weight * terms["contact_bce"]
    if out.distance is not None:
        if "object_distance" not in batch:
            raise KeyError("distance_weight > 0 needs each link's distance to the nearest box, object_distance.npy, "
                           f"which schema-2 data hold; this batch has {sorted(batch)}")
        terms["distance_mse"] = F.mse_loss(out.distance, batch["object_distance"])
        loss = loss + heads.distance_weight * terms["distance_mse"]
    if out.next_distance is not None:
        if "next_object_distance" not in batch:
            raise KeyError("next_distance_weight > 0 needs each link's distance to the nearest box at t+1, "
                           f"next_object_distance (in_memory schema-2 data); this batch has {sorted(batch)}")
        target = batch["next_object_distance"]
        known = torch.isfinite(target)  # NaN at an episode's last step, which has no next one
        error = torch.where(known, out.next_distance - target.nan_to_num(), torch.zeros_like(target))
        terms["next_distance_mse"] = error.square().sum() / known.sum().clamp_min(1)
        loss = loss + heads.next_distance_weight * terms["next_distance_mse"]
    if out.force_logvar is not None and "force" in out.predictions:
        error = out.predictions["force"].detach() - take(batch, TARGET_KEYS["force"])
        terms["force_nll"] = 0.5 * (out.force_logvar + error.square() * torch.exp(-out.force_logvar)).mean()
        loss = loss + heads.variance_weight * terms["force_nll"]
    return loss


def check_finite(stage: str, step: int, batch: Mapping[str, Tensor], terms: dict[str, Tensor]) -> None:
    """FloatingPointError naming the non-finite terms, and the batch keys that hold non-finite values."""
    if torch.isfinite(torch.stack([t.detach() for t in terms.values()])).all():
        return
    bad = ", ".join(f"{k}={t.item()}" for k, t in terms.items() if not torch.isfinite(t))
    bad_keys = [k for k, v in batch.items()
                if torch.is_tensor(v) and v.is_floating_point() and not torch.isfinite(v).all()
                and k not in NEXT_STEP_KEYS]  # NaN by design at an episode's last step
    hint = f"non-finite values in batch keys {bad_keys}" if bad_keys else "the batch is finite: diverging? lower lr"
    raise FloatingPointError(f"non-finite loss term(s) in {stage} at global step {step}: {bad} ({hint})")
