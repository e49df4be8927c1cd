"""`vtp predict` writes what it predicted: one ``.npz`` per split, keyed by sample, in physical units."""

from __future__ import annotations

from pathlib import Path

import lightning.pytorch as pl
import numpy as np
from lightning.pytorch.callbacks import BasePredictionWriter

from vtp.core.files import atomic_file, refuse_existing, refuse_input
from vtp.core.schema import sample_key


class PredictionWriter(BasePredictionWriter):
    """Collects ``predict_step``'s outputs and writes them at the end of the pass.

    The file holds ``key`` (the samples' ``ep{episode}t{step}`` keys, in the order read), ``episode``,
    ``step``, and one array per output, named as vtp.core.modalities names them for `vtp.Predictor` and the
    ONNX export alike (``next_proprio``, ``next_force``: rad/m and N; ``flow``: px, [N, 64, 64, 2];
    ``next_contact``, ``next_force_std``, ``next_object_distance`` where the model has those heads; the
    ``encoded`` and ``conditioned`` latents).
    ``np.load(path)`` reads it; ``pandas.DataFrame(list(np.load(path)["next_force"]))`` tabulates a modality.
    """

    def __init__(self, path: str | Path | None = None, split: str = "test", overwrite: bool = False,
                 inputs: list[tuple[str, Path]] = ()):
        """``overwrite``: replace an existing file (refused otherwise, before the pass); ``inputs``: (what,
        path) of the files the run reads, which the file must not be (vtp.core.files.refuse_input)."""
        super().__init__(write_interval="batch")
        self.path, self.split = (Path(path) if path else None), split
        self.overwrite, self.inputs = overwrite, list(inputs)
        self.rows: dict[str, list[np.ndarray]] = {}
        self.written: Path | None = None

    def target(self, trainer: pl.Trainer) -> Path:
        path = self.path or Path(trainer.log_dir or ".") / f"predictions_{self.split}.npz"
        if trainer.world_size > 1:  # each rank predicts its own shards
            path = path.with_name(f"{path.stem}_rank{trainer.global_rank}{path.suffix}")
        return path

    def on_predict_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        """Before the pass: the file may not be an input, nor an existing file without ``overwrite``."""
        path = self.target(trainer)
        refuse_input(path, self.inputs, flag="--predictions")
        refuse_existing(path, self.overwrite, flag="--predictions", switch="--overwrite true")

    def on_predict_epoch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self.rows = {}

    def write_on_batch_end(self, trainer, pl_module, prediction: dict, batch_indices, batch, batch_idx: int,
                           dataloader_idx: int = 0) -> None:
        for name, value in prediction.items():  # named and laid out as vtp.model.trained.physical_outputs gives them
            self.rows.setdefault(name, []).append(value.detach().cpu().numpy())

    def on_predict_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if not self.rows:
            return
        arrays = {k: np.concatenate(v) for k, v in self.rows.items()}
        if "episode" in arrays and "step" in arrays:
            arrays["key"] = np.array([sample_key(int(e), int(s)) for e, s in zip(arrays["episode"], arrays["step"])])
        path = self.target(trainer)
        with atomic_file(path) as f:  # whole or not at all; a full disk: vtp.core.files.DiskFullError
            np.savez(f, **arrays)
        self.written = path
        self.rows = {}


def load_predictions(path: str | Path) -> dict[str, np.ndarray]:
    """A predictions file as a dict of arrays (no pickle)."""
    with np.load(path, allow_pickle=False) as f:
        return {k: f[k] for k in f.files}

