"""The dataset statistics a model holds (vtp.data.normalization.Statistics), under ``stats`` in its state dict.

State-dict keys are ``stats.mean_{modality}`` and ``stats.std_{modality}``; checkpoints written before the
statistics were a module of their own held them as ``norm_mean_{modality}`` on the model itself, which
``rename_old_keys`` maps.
"""

from __future__ import annotations

from torch import Tensor, nn

from vtp.core.modalities import SPECS
from vtp.data.normalization import Statistics

__all__ = ["Statistics", "rename_old_keys"]

OLD_PREFIX = "norm_"  # norm_mean_proprio -> stats.mean_proprio


def rename_old_keys(module: nn.Module, state_dict: dict[str, Tensor], prefix: str, *_) -> None:
    """A load_state_dict pre-hook of the model holding ``stats``: an old checkpoint's ``{prefix}norm_mean_{m}``
    becomes ``{prefix}stats.mean_{m}``, in place."""
    for m in [s.name for s in SPECS.values() if s.own_stats]:
        for kind in ("mean", "std"):
            old = f"{prefix}{OLD_PREFIX}{kind}_{m}"
            if old in state_dict:
                state_dict[f"{prefix}stats.{kind}_{m}"] = state_dict.pop(old)
