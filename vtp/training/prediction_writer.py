"""`vtp predict` writes what it predicted: one ``.npz`` per split, keyed by sample, in physical units."""

from __future__ import annotations

import os
from pathlib import Path

import lightning.pytorch as pl
import numpy as np
from lightning.pytorch.callbacks import BasePredictionWriter

from vtp.core.schema import sample_key


class PredictionWriter(BasePredictionWriter):
    """Collects ``predict_step``'s outputs and writes them at the end of the pass.

    The file holds ``key`` (the samples' ``ep{episode}t{step}`` keys, in the order read), ``episode``,
    ``step``, one array per predicted modality under its target's name (``next_proprio``, ``next_force``:
    rad/m and N; ``flow``: px, [N, 64, 64, 2]), ``next_contact`` (each link's probability of contact at t+1,
    where the model has a contact head), ``next_force_std`` (N, where it has a variance head),
    ``next_object_distance`` (m, where it has a next-distance head) and the ``encoded`` and ``conditioned``
    latents.
    ``np.load(path)`` reads it; ``pandas.DataFrame(list(np.load(path)["next_force"]))`` tabulates a modality.
    """

    TARGET_NAMES = {"proprio": "next_proprio", "force": "next_force", "flow": "flow", "contact": "next_contact",
                    "force_std": "next_force_std"}

    def __init__(self, path: str | Path | None = None, split: str = "test"):
        super().__init__(write_interval="batch")
        self.path, self.split = (Path(path) if path else None), split
        self.rows: dict[str, list[np.ndarray]] = {}
        self.written: Path | None = None

    def on_predict_epoch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self.rows = {}

    def write_on_batch_end(self, trainer, pl_module, prediction: dict, batch_indices, batch, batch_idx: int,
                           dataloader_idx: int = 0) -> None:
        for name, value in prediction.items():
            array = value.detach().cpu()
            if name == "flow":  # stored channels-last, as flow.npy is
                array = array.permute(0, 2, 3, 1)
            self.rows.setdefault(self.TARGET_NAMES.get(name, name), []).append(array.numpy())

    def on_predict_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if not self.rows:
            return
        arrays = {k: np.concatenate(v) for k, v in self.rows.items()}
        if "episode" in arrays and "step" in arrays:
            arrays["key"] = np.array([sample_key(int(e), int(s)) for e, s in zip(arrays["episode"], arrays["step"])])
        path = self.path or Path(trainer.log_dir or ".") / f"predictions_{self.split}.npz"
        if trainer.world_size > 1:  # each rank predicts its own shards
            path = path.with_name(f"{path.stem}_rank{trainer.global_rank}{path.suffix}")
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(tmp, **arrays)
        os.replace(tmp, path)
        self.written = path
        self.rows = {}


def load_predictions(path: str | Path) -> dict[str, np.ndarray]:
    """A predictions file as a dict of arrays (no pickle)."""
    with np.load(path, allow_pickle=False) as f:
        return {k: f[k] for k in f.files}

