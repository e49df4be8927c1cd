"""A trained model from a `vtp fit` checkpoint, read without unpickling anything but data."""

from __future__ import annotations

from pathlib import Path

from vtp.model.checkpoint import CheckpointError, current_hparams, read_checkpoint
from vtp.model.module import PerceptionModule


def load_model(ckpt_path: str | Path, checkpoint: dict | None = None) -> PerceptionModule:
    """The model of a `vtp fit` checkpoint, in eval mode, read without unpickling anything but data
    (``checkpoint``: the file's content when the caller has read it already)."""
    checkpoint = checkpoint or read_checkpoint(ckpt_path)
    # LightningCLI adds its own "_class_path"/"_instantiator" entries; current_hparams upgrades older checkpoints
    hparams = current_hparams({k: v for k, v in checkpoint["hyper_parameters"].items() if not k.startswith("_")})
    try:
        model = PerceptionModule(**hparams)
        model.load_state_dict(checkpoint["state_dict"])
    except (TypeError, ValueError, RuntimeError) as err:
        raise CheckpointError(f"checkpoint {ckpt_path} does not match this vtp's model: {err}") from None
    return model.eval()
