"""A trained model from a `vtp fit` checkpoint, read without unpickling anything but data.

``load_cvae`` gives the network and its statistics alone (vtp.model.trained.TrainedCVAE): what the
Predictor, the export and control's rollouts run. ``load_model`` gives the whole training module,
metrics included, for the tools that evaluate or probe it as it was trained (vtp analyze).
"""

from __future__ import annotations

from pathlib import Path

from vtp.model.checkpoint import CheckpointError, current_hparams, read_checkpoint
from vtp.model.module import PerceptionModule
from vtp.model.trained import TrainedCVAE

NETWORK_PREFIXES = ("model.", "stats.")  # the state-dict entries of the network and its statistics


def checkpoint_hparams(checkpoint: dict, where: object = "the checkpoint") -> dict:
    """The model's hyperparameters: LightningCLI's own "_class_path"/"_instantiator" entries dropped, and the
    network's settings in one block (vtp.model.checkpoint.current_hparams)."""
    return current_hparams({k: v for k, v in checkpoint["hyper_parameters"].items() if not k.startswith("_")}, where)


def load_cvae(ckpt_path: str | Path, checkpoint: dict | None = None) -> TrainedCVAE:
    """The network and statistics of a `vtp fit` checkpoint, in eval mode, without the training module
    (``checkpoint``: the file's content when the caller has read it already)."""
    checkpoint = checkpoint or read_checkpoint(ckpt_path)
    state = {k: v for k, v in checkpoint["state_dict"].items() if k.startswith(NETWORK_PREFIXES)}
    hparams = checkpoint_hparams(checkpoint, ckpt_path)
    try:
        model = TrainedCVAE(hparams)
        model.load_state_dict(state)
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        raise CheckpointError(f"checkpoint {ckpt_path} does not match this vtp's model: {err}") from None
    return model.eval()


def load_model(ckpt_path: str | Path, checkpoint: dict | None = None) -> PerceptionModule:
    """The training module of a `vtp fit` checkpoint, in eval mode, metrics included."""
    checkpoint = checkpoint or read_checkpoint(ckpt_path)
    hparams = checkpoint_hparams(checkpoint, ckpt_path)
    try:
        model = PerceptionModule(**hparams)
        model.load_state_dict(checkpoint["state_dict"])
    except (TypeError, ValueError, RuntimeError) as err:
        raise CheckpointError(f"checkpoint {ckpt_path} does not match this vtp's model: {err}") from None
    return model.eval()
