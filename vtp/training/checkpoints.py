"""Checkpoints during a fit: a true last one after every epoch, and a resume exactly where a run stopped.

(Reading a checkpoint safely is vtp.model.checkpoint's job.)
"""

from __future__ import annotations

import random
import re
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import numpy as np
import torch
from lightning.pytorch.callbacks import Callback, ModelCheckpoint


class LastCheckpoint(ModelCheckpoint):
    """``last.ckpt`` rewritten after every training epoch, whatever the monitored metric did.

    (Lightning's ``save_last`` rewrites it only when a top-k checkpoint is saved, so after a run whose best
    epoch came early it held that epoch, and a resume from it redid the epochs after it.) ``dirpath``
    None resolves as ModelCheckpoint does: the logger's ``version_N/checkpoints``.
    """

    def __init__(self, dirpath: str | Path | None = None):
        super().__init__(dirpath=dirpath, filename="last", monitor=None, save_top_k=1, save_last=False,
                         enable_version_counter=False)

    @property
    def state_key(self) -> str:
        return "LastCheckpoint"


class StepSeed(Callback):
    """Seed torch, numpy and random before each training step from (seed, global step).

    Lightning restores weights, optimiser and loop counters on resume but not the random generators, and
    the draws made between steps (a loader's worker seeds) fall at other points of a resumed run; seeded
    per step, a resumed run draws the same latent samples as an uninterrupted one (a few µs a step).
    """

    def __init__(self, seed: int):
        self.seed = int(seed)

    def on_train_batch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule, batch: Any, batch_idx: int) -> None:
        seed = (self.seed * 1_000_003 + trainer.global_step) % 2**32
        torch.default_generator.manual_seed(seed)  # not torch.manual_seed: it seeds every backend, ~1.5 ms
        if pl_module.device.type == "cuda":
            torch.cuda.manual_seed(seed)
        np.random.seed(seed)
        random.seed(seed)


def run_version_of(ckpt_path: str | Path, save_dir: str | Path, name: str) -> str | None:
    """``version_N`` if ``ckpt_path`` lies in ``save_dir/name/version_N/checkpoints/``: the run to continue."""
    path = Path(ckpt_path).resolve()
    run = path.parent.parent
    if path.parent.name == "checkpoints" and re.fullmatch(r"version_\d+", run.name) and \
            run.parent == (Path(save_dir) / name).resolve():
        return run.name
    return None
