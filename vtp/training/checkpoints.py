"""Checkpoints during a fit: a true last one after every epoch, a resume exactly where a run stopped,
checkpoint files written whole or not at all, and every checkpoint Lightning loads read weights-only.

(Reading a checkpoint safely is vtp.model.checkpoint's job.)
"""

from __future__ import annotations

import io
import random
import re
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import numpy as np
import torch
from lightning.pytorch.callbacks import Callback, ModelCheckpoint
from lightning.pytorch.plugins.io import TorchCheckpointIO

from vtp.core.files import write_bytes
from vtp.model.checkpoint import CheckpointError, read_checkpoint

NAMED = ("last", "best")  # the --ckpt_path values that name a checkpoint of a checkpoint folder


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


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning's checkpoint files (ModelCheckpoint's, LastCheckpoint's, ``trainer.save_checkpoint``),
    written through vtp.core.files: serialised in memory, then written under a temporary name in the target
    folder and renamed. (Lightning's own local write went through a temporary file in the system's temporary
    folder and a copy across file systems, which on a full disk left a truncated checkpoint under its final
    name.) A full disk raises vtp.core.files.DiskFullError, naming the file and its size; a path with a
    protocol (s3://...) is Lightning's to write."""

    def save_checkpoint(self, checkpoint: dict[str, Any], path: Any, storage_options: Any | None = None) -> None:
        if storage_options is not None or "://" in str(path):
            super().save_checkpoint(checkpoint, path, storage_options)
            return
        buffer = io.BytesIO()
        torch.save(checkpoint, buffer)
        write_bytes(Path(path), buffer.getvalue())

    def load_checkpoint(
        self, path: Any, map_location: Any | None = None, weights_only: bool | None = None
    ) -> dict[str, Any]:
        """Every checkpoint Lightning loads (a resume; ``ckpt_path="last"`` or ``"best"`` resolved by Lightning,
        as a test after a fit does) read by vtp.model.checkpoint.read_checkpoint, weights-only whatever
        ``weights_only`` Lightning passes: one holding code is refused (CheckpointError, one line), never run.
        A path with a protocol is Lightning's to read, weights-only too."""
        if "://" in str(path):
            return super().load_checkpoint(path, map_location, weights_only=True)
        return read_checkpoint(path)


class StepSeed(Callback):
    """Seed torch, numpy and random before each training step from (seed, global step).

    Lightning restores weights, optimiser and loop counters on resume but not the random generators, and
    the draws made between steps (a loader's worker seeds) fall at other points of a resumed run; seeded
    per step, a resumed run draws the same latent samples as an uninterrupted one (a few µs a step).
    """

    def __init__(self, seed: int):
        self.seed = int(seed)

    def on_train_batch_start(
        self, trainer: pl.Trainer, pl_module: pl.LightningModule, batch: Any, batch_idx: int
    ) -> None:
        seed = (self.seed * 1_000_003 + trainer.global_step) % 2**32
        # not torch.manual_seed: it seeds every backend, dearer than a small model's step
        torch.default_generator.manual_seed(seed)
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


def checkpoint_folder(dirpath: str | Path | None, save_dir: str | Path | None, name: str | None,
                      version: int | str | None) -> Path | None:
    """The folder a fit's checkpoints go to: ``dirpath`` where given, else the run's ``checkpoints`` folder
    (``save_dir/name/version_N/checkpoints``, as ModelCheckpoint puts them), where the run is named (an
    explicit ``version``); None otherwise (a new version, which holds nothing yet)."""
    if dirpath:
        return Path(dirpath)
    if save_dir is None or version is None:
        return None
    version_dir = version if isinstance(version, str) else f"version_{version}"
    return Path(save_dir) / (name or "") / version_dir / "checkpoints"


def named_checkpoint(named: str, folder: Path | None) -> Path:
    """The file ``--ckpt_path last`` or ``--ckpt_path best`` names in the checkpoint folder ``folder``: the
    newest ``last*.ckpt`` (as Lightning picks it), or the one checkpoint beside it. CheckpointError, one line,
    where there is no folder to look in, or no such file, or more than one that could be ``best``."""
    if folder is None:
        raise CheckpointError(f"--ckpt_path {named} names a checkpoint of a fit's checkpoint folder: give that folder "
                              "(--checkpoint.dirpath DIR, or --trainer.logger.init_args.version N of its run), or "
                              "name the checkpoint file")
    held = sorted(folder.glob("*.ckpt")) if folder.is_dir() else []
    last = [p for p in held if p.name.startswith("last")]
    if named == "last":
        if not last:
            raise CheckpointError(f"--ckpt_path last: {folder} holds no last.ckpt (a fit writes one after each epoch); "
                                  "name the checkpoint file, or leave out --ckpt_path to start a new fit")
        return max(last, key=lambda p: p.stat().st_mtime)
    best = [p for p in held if p not in last]
    if len(best) != 1:
        found = f"{len(best)} checkpoints besides last.ckpt ({', '.join(p.name for p in best[:3])})" if best else \
            "no checkpoint besides last.ckpt"
        raise CheckpointError(f"--ckpt_path best: {folder} holds {found}; name the checkpoint file to load")
    return best[0]
