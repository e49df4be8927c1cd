"""The dataset statistics a model holds as buffers: a checkpoint de-normalises its predictions on its own.

State-dict keys are ``stats.mean_{modality}`` and ``stats.std_{modality}``; checkpoints written before this
module existed held them as ``norm_mean_{modality}`` on the model itself, which ``rename_old_keys`` maps.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from vtp.core.layout import Layout
from vtp.data.normalization import STAT_MODALITIES, Normalization, stat_shapes

OLD_PREFIX = "norm_"  # norm_mean_proprio -> stats.mean_proprio


class Statistics(nn.Module):
    """Per-modality mean and std buffers of a robot's modalities (identity until loaded)."""

    def __init__(self, layout: Layout):
        super().__init__()
        self.modalities = list(stat_shapes(layout))
        for m, n in stat_shapes(layout).items():
            self.register_buffer(f"mean_{m}", torch.zeros(n))
            self.register_buffer(f"std_{m}", torch.ones(n))

    def normalization(self) -> Normalization:
        return Normalization({m: getattr(self, f"mean_{m}") for m in self.modalities},
                             {m: getattr(self, f"std_{m}") for m in self.modalities})

    def load(self, norm: Normalization) -> bool:
        """Copy ``norm`` into the buffers; whether that changed statistics loaded before (not the identity)."""
        before = [b.clone() for b in self.buffers()]
        had = not self.is_identity()
        for m in [m for m in self.modalities if m in norm.mean]:  # a modality the data lack keeps its own
            for kind, stats in (("mean", norm.mean), ("std", norm.std)):
                buf = getattr(self, f"{kind}_{m}")
                value = torch.as_tensor(stats[m], dtype=buf.dtype, device=buf.device).reshape(-1)
                if value.shape != buf.shape:
                    raise ValueError(f"{kind} of {m!r} has shape {tuple(value.shape)}, expected {tuple(buf.shape)}")
                buf.copy_(value)
        return had and not all(torch.allclose(a, b) for a, b in zip(before, self.buffers()))

    def is_identity(self) -> bool:
        return all(bool((getattr(self, f"mean_{m}") == 0).all() and (getattr(self, f"std_{m}") == 1).all())
                   for m in self.modalities)


def rename_old_keys(module: nn.Module, state_dict: dict[str, Tensor], prefix: str, *_) -> None:
    """A load_state_dict pre-hook of the model holding ``stats``: an old checkpoint's ``{prefix}norm_mean_{m}``
    becomes ``{prefix}stats.mean_{m}``, in place."""
    for m in STAT_MODALITIES:
        for kind in ("mean", "std"):
            old = f"{prefix}{OLD_PREFIX}{kind}_{m}"
            if old in state_dict:
                state_dict[f"{prefix}stats.{kind}_{m}"] = state_dict.pop(old)
