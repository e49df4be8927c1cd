"""A callback that records which samples each rank read: to check that DDP ranks read disjoint data, and every
sample of a split once between them."""

from __future__ import annotations

import json
from pathlib import Path

import lightning.pytorch as pl


class SampleAudit(pl.Callback):
    """Writes the (episode, step) pairs each rank read into ``out_dir``: ``samples_rank{R}_epoch{E}.json`` after
    each training epoch, ``val_rank{R}_epoch{E}.json`` after each validation pass (not the sanity check) and
    ``test_rank{R}.json`` after a test."""

    def __init__(self, out_dir: str):
        self.out_dir = Path(out_dir)
        self.seen: list[tuple[int, int]] = []
        self.evaluated: list[tuple[int, int]] = []

    @staticmethod
    def _pairs(batch) -> list[tuple[int, int]]:
        return list(zip(batch["episode"].tolist(), batch["step"].tolist()))

    def _write(self, name: str, pairs: list) -> None:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        (self.out_dir / name).write_text(json.dumps(pairs))

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        self.seen.extend(self._pairs(batch))

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        self._write(f"samples_rank{trainer.global_rank}_epoch{trainer.current_epoch}.json", self.seen)
        self.seen = []

    def on_validation_batch_start(self, trainer, pl_module, batch, batch_idx, dataloader_idx=0) -> None:
        if not trainer.sanity_checking:
            self.evaluated.extend(self._pairs(batch))

    def on_validation_epoch_end(self, trainer, pl_module) -> None:
        if not trainer.sanity_checking:
            self._write(f"val_rank{trainer.global_rank}_epoch{trainer.current_epoch}.json", self.evaluated)
        self.evaluated = []

    def on_test_batch_start(self, trainer, pl_module, batch, batch_idx, dataloader_idx=0) -> None:
        self.evaluated.extend(self._pairs(batch))

    def on_test_epoch_end(self, trainer, pl_module) -> None:
        self._write(f"test_rank{trainer.global_rank}.json", self.evaluated)
        self.evaluated = []
