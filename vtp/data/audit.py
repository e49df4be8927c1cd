"""A callback that records which samples each rank trained on: to check that DDP ranks read disjoint data."""

from __future__ import annotations

import json
from pathlib import Path

import lightning.pytorch as pl


class SampleAudit(pl.Callback):
    """Writes ``samples_rank{R}_epoch{E}.json`` (episode, step pairs) into ``out_dir`` after each training epoch."""

    def __init__(self, out_dir: str):
        self.out_dir = Path(out_dir)
        self.seen: list[tuple[int, int]] = []

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        self.seen.extend(zip(batch["episode"].tolist(), batch["step"].tolist()))

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        path = self.out_dir / f"samples_rank{trainer.global_rank}_epoch{trainer.current_epoch}.json"
        path.write_text(json.dumps(self.seen))
        self.seen = []
