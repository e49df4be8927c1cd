"""Checkpoints: read safely, keep a true last one, and resume a run exactly where it stopped.

Every checkpoint vtp reads goes through ``read_checkpoint`` (``torch.load(weights_only=True)``): a
checkpoint is data, and one holding a pickled callable is refused instead of executed.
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

# hyperparameters of older checkpoints that the model no longer takes (the figures moved to PredictionFigures)
RETIRED_HPARAMS = ("n_figure_samples", "flow_viz_max")


def current_hparams(hparams: dict) -> dict:
    """A checkpoint's model hyperparameters as this vtp takes them: the retired ones dropped, and ``residual``
    False where it is absent (checkpoints from before residual decoding decoded s_t+1 directly)."""
    out = {k: v for k, v in hparams.items() if k not in RETIRED_HPARAMS}
    out.setdefault("residual", False)
    return out


class CheckpointError(ValueError):
    """A checkpoint that is missing, damaged, or holds more than tensors and plain data."""


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """The checkpoint's dict, loaded without running any code it may hold."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} not found (fit writes them under runs/NAME/version_N/checkpoints/)")
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # pickle, zip and torch errors alike: one message
        if "Weights only load failed" in str(err) and "GLOBAL" in str(err):  # a class or function to import
            found = re.search(r"GLOBAL (\S+)", str(err))
            raise CheckpointError(
                f"checkpoint {path} holds objects other than tensors and plain data ({found.group(1) if found else '?'}), "
                "which vtp refuses to unpickle "
                "(a checkpoint can run code when loaded: only a file written by `vtp fit` is safe)"
            ) from None
        detail = str(err).splitlines()[0] if "Weights only" not in str(err) else "not a torch checkpoint, or damaged"
        raise CheckpointError(f"checkpoint {path} cannot be read ({type(err).__name__}: {detail})") from None
    for key in ("state_dict", "hyper_parameters"):
        if not isinstance(checkpoint, dict) or key not in checkpoint:
            raise CheckpointError(f"checkpoint {path} has no {key!r}: not written by `vtp fit`")
    return checkpoint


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
