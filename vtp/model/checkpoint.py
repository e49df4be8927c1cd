"""Reading a checkpoint safely: every checkpoint vtp reads goes through ``read_checkpoint``
(``torch.load(weights_only=True)``), so one holding a pickled callable is refused instead of executed. Lightning's
own loads (a resume, ``ckpt_path="last"``) come here too, through vtp.training.checkpoints.AtomicCheckpointIO.

``weights_only`` is passed explicitly: torch's ``TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD`` environment variable turns
off the restricted unpickler only for a call that leaves it unset, so that variable cannot make a load run code.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import torch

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
    if path.is_dir():
        raise CheckpointError(f"checkpoint {path} is a folder: name a .ckpt file (a fit's checkpoint folder holds "
                              "last.ckpt and best-*.ckpt)")
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} not found (fit writes them under runs/NAME/version_N/checkpoints/)")
    if path.stat().st_size == 0:
        raise CheckpointError(f"checkpoint {path} cannot be read: it is empty (0 bytes; a write that did not finish?)")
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
        lines = str(err).strip().splitlines()  # an EOFError of a truncated pickle has no message at all
        detail = lines[0].split(". This is an internal")[0] if lines else "it ends too early: truncated"
        if "Weights only" in str(err):
            detail = "not a torch checkpoint, or damaged"
        raise CheckpointError(f"checkpoint {path} cannot be read ({type(err).__name__}: {detail})") from None
    for key in ("state_dict", "hyper_parameters"):
        if not isinstance(checkpoint, dict) or key not in checkpoint:
            raise CheckpointError(f"checkpoint {path} has no {key!r}: not written by `vtp fit`")
    return checkpoint
