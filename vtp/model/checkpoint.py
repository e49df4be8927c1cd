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

# the network's settings as checkpoints of vtp 0.1.0 kept them before CVAEConfig: flat, beside the training's
FLAT_NETWORK = ("inputs", "outputs", "latent_dim", "code_dim", "hidden_dim", "depth", "cnn_channels", "logvar_min",
                "logvar_max", "residual")
FLAT_HEADS = ("contact_weight", "distance_weight", "variance_weight", "next_distance_weight")
RETIRED_HPARAMS = ("n_figure_samples", "flow_viz_max")  # hyperparameters only a vtp before 0.1.0 wrote


def older_than_current(hparams: dict, state: dict | None = None) -> list[str]:
    """What marks a checkpoint as written by a vtp before 0.1.0, which this vtp does not read: each as a phrase.

    Args:
        hparams: the checkpoint's ``hyper_parameters``.
        state: its ``state_dict``; None: not known.

    Returns:
        The marks found (empty for a checkpoint this vtp reads): hyperparameters retired since, no robot layout or
        no residual setting in flat hyperparameters, statistics under the old ``norm_`` keys.
    """
    found = [f"its hyperparameters hold {k}" for k in RETIRED_HPARAMS if k in hparams]
    if "network" not in hparams:
        found += [f"its hyperparameters hold no {k}" for k in ("layout", "residual") if hparams.get(k) is None]
    if state is not None and any(k.startswith("norm_") for k in state):
        found.append("its statistics are under norm_* keys")
    return found


def refuse_older(hparams: dict, state: dict | None, where: object) -> None:
    """CheckpointError, in one line naming what marks it and what to run, for a checkpoint of a vtp before 0.1.0."""
    if marks := older_than_current(hparams, state):
        raise CheckpointError(f"checkpoint {where} was written by a vtp older than 0.1.0 ({'; '.join(marks)}), which "
                              "this vtp does not read: refit it with `vtp fit` on its data")


def current_hparams(hparams: dict, where: object = "the checkpoint") -> dict:
    """A checkpoint's model hyperparameters as this vtp takes them: the network's settings in one block,
    ``network`` (vtp.model.cvae.CVAEConfig). A checkpoint whose settings are flat (every `vtp fit` of 0.1.0 before
    that block) has them moved into it, unchanged, so that it predicts as it did.

    Args:
        hparams: the checkpoint's ``hyper_parameters``.
        where: the checkpoint, as a message names it.

    Returns:
        The hyperparameters, with ``network``.

    Raises:
        CheckpointError: hyperparameters of no vtp model, or of one older than 0.1.0 (no robot layout, or settings
            that vtp 0.1.0 no longer took), which only a refit serves.
    """
    if "network" in hparams:
        return dict(hparams)
    if "inputs" not in hparams or "outputs" not in hparams:
        raise CheckpointError(f"checkpoint {where} holds no network settings (hyperparameters {sorted(hparams)}): "
                              "not written by `vtp fit`")
    refuse_older(hparams, None, where)
    out = {k: v for k, v in hparams.items() if k not in (*FLAT_NETWORK, *FLAT_HEADS)}
    out["network"] = {**{k: hparams[k] for k in FLAT_NETWORK if k in hparams},
                      "heads": {k: hparams[k] for k in FLAT_HEADS if k in hparams}}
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
            name = found.group(1) if found else "?"
            raise CheckpointError(
                f"checkpoint {path} holds objects other than tensors and plain data ({name}), "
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
    if checkpoint["hyper_parameters"]:  # a model's (Lightning keeps none for a module that saves none)
        refuse_older(checkpoint["hyper_parameters"], checkpoint["state_dict"], path)
    return checkpoint
