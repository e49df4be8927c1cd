"""The optimiser and the learning-rate schedule of a fit: AdamW, then a per-epoch warm-up and cosine decay."""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Mapping
from typing import Any

import torch
from lightning.pytorch.utilities import rank_zero_warn


def optimizer_and_schedule(parameters: Iterable[torch.nn.Parameter], hparams: Mapping, max_epochs: int | None) -> Any:
    """What ``configure_optimizers`` returns for PerceptionModule's ``lr``, ``weight_decay``, ``lr_schedule``,
    ``lr_warmup_epochs`` and ``lr_min_ratio`` over a fit of ``max_epochs``."""
    # fused: one kernel for all parameters instead of a Python loop over each tensor, a large part of a small
    # model's CPU step
    optimizer = torch.optim.AdamW(parameters, lr=hparams["lr"], weight_decay=hparams["weight_decay"], fused=True)
    if hparams["lr_schedule"] == "constant":
        return optimizer
    if max_epochs is None or max_epochs < 1:  # a fit bounded by max_steps or time only
        rank_zero_warn("lr_schedule 'cosine' decays over trainer.max_epochs, which is not set: constant lr")
        return optimizer
    factor = functools.partial(warmup_cosine, warmup=hparams["lr_warmup_epochs"], last=max_epochs - 1,
                               floor=hparams["lr_min_ratio"])
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
    return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "epoch"}}


def warmup_cosine(epoch: int, warmup: int, last: int, floor: float) -> float:
    """The learning-rate factor of ``epoch``: linear up to 1 over ``warmup`` epochs, then cosine down to ``floor``
    in epoch ``last``."""
    if epoch < warmup:
        return (epoch + 1) / (warmup + 1)
    progress = min(1.0, (epoch - warmup) / max(1, last - warmup))
    return floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * progress))
