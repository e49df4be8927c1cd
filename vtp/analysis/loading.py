"""Load a trained checkpoint with its data, and run it over a split: the one data pass of every analysis.

``ordered_batches`` gives a split in its fixed shard order, ``collect_latents`` runs the model over
it (mean latents under no_grad, force in N as the shards hold it), and ``checkpoint_mi`` is Table 1's cell
pair for a checkpoint (the sweep's MI); `vtp analyze latent` and the LatentSpaceMonitor use the same two.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from vtp.core.modalities import keys_for
from vtp.data.datamodule import ShardDataModule
from vtp.data.normalization import Statistics, stored_key
from vtp.inference.loading import load_model
from vtp.model.checkpoint import current_hparams, read_checkpoint


def load_datamodule(ckpt_path: str | Path, data: str | Path | None = None, batch_size: int = 256,
                    num_workers: int = 0, extra_keys: tuple[str, ...] = (), checkpoint: dict | None = None,
                    ) -> ShardDataModule:
    """The data module the checkpoint was trained with (or the folder ``data``), decoding what the model needs."""
    checkpoint = checkpoint or read_checkpoint(ckpt_path)
    saved, hp = checkpoint.get("datamodule_hyper_parameters", {}), checkpoint["hyper_parameters"]
    root = data or saved.get("root")
    if root is None:
        raise ValueError(f"{ckpt_path} does not say which data it was trained on: pass --data DIR")
    network = current_hparams(hp, ckpt_path)["network"]
    keys = sorted(set(keys_for(network["inputs"], network["outputs"])) | set(extra_keys) | {"force", "next_force"})
    # dm.statistics stay the data folder's: the callers standardise with the model's own statistics
    # (model_normalization), and can tell when the two differ
    return ShardDataModule(root=str(root), batch_size=batch_size, num_workers=num_workers, keys=keys)


LATENT_FIELDS = ("encoded", "conditioned", "force", "episode", "step")
# the batch keys collect_latents reads as the shards hold them (vtp.data.normalization.stored_key): force in N
PHYSICAL_KEYS = ("force", "next_force")


class InputError(ValueError):
    """A checkpoint, data folder or option an analysis cannot use: its command reports it in one line."""


class MissingForce(KeyError):
    """The batches carry no force at t: nothing to relate the latent space to."""


def analysis_keys(model, extra: Sequence[str] = ()) -> list[str]:
    """Batch keys the latents need (the model's inputs and the action), plus the force at t (and ``extra``)."""
    keys = {"action", "force", *model.inputs, *extra}
    return sorted(keys)


def model_normalization(model) -> Statistics:
    """The model's own statistics (those it was trained with), which the analyses standardise batches with.

    Args:
        model: a trained PerceptionModule (or anything with its ``normalization()``).

    Returns:
        The very statistics the model holds (standardising moves them to the batch's device, never the model's).
    """
    return model.normalization()


def analysis_folder(ckpt_path: str | Path, analysis: str) -> Path:
    """An analysis' default output folder, ``<run>/analysis/<analysis>``: ``<run>`` is the folder holding
    ``checkpoints/`` (else the checkpoint's own)."""
    parent = Path(ckpt_path).resolve().parent
    run = parent.parent if parent.name == "checkpoints" else parent
    return run / "analysis" / analysis


def split_size(dm, split: str) -> int | None:
    samples = getattr(dm, "samples", None)
    try:
        return int(samples(split)) if callable(samples) else None
    except (KeyError, TypeError):
        return None


def ordered_batches(dm, split: str, keys: Sequence[str] | None, norm=None, batch_size: int = 256,
                    max_samples: int | None = None, stored: Sequence[str] = ()) -> Iterator[dict]:
    """The first ``max_samples`` samples of ``split``, in batches, always in the same order.

    With a ``ShardDataModule``: its ``split_loader`` (stored order, in this
    process, whatever the rank or the split's shuffling), decoding only ``keys``, standardised with
    ``norm`` (default: the data module's), the keys ``stored`` also as the shards hold them
    (vtp.data.normalization.stored_key); ``keys`` None: the data module's. Any other data module: its
    ``{split}_dataloader()``, truncated.
    """
    if max_samples is not None and max_samples <= 0:
        return
    if hasattr(dm, "split_loader"):
        loader = dm.split_loader(split, keys=None if keys is None else list(keys), normalization=norm,
                                 batch_size=batch_size, stored=stored)
    else:
        loader = getattr(dm, f"{split}_dataloader")()
    seen = 0
    for batch in loader:
        n = len(batch["action"])
        if max_samples is not None and seen + n > max_samples:
            batch = {k: v[: max_samples - seen] for k, v in batch.items()}
            n = max_samples - seen
        yield batch
        seen += n
        if max_samples is not None and seen >= max_samples:
            return


@dataclass
class Latents:
    encoded: np.ndarray  # [N, latent]
    conditioned: np.ndarray  # [N, latent]
    force: np.ndarray  # [N, links], N
    episode: np.ndarray  # [N] (-1 where the batches carry none)
    step: np.ndarray  # [N]
    next_force: np.ndarray | None = None  # [N, links], N, where the batches carry "next_force"

    def __len__(self) -> int:
        return len(self.encoded)


@torch.no_grad()
def collect_latents(model, batches, progress: tqdm | None = None) -> Latents:
    """Encoded (mean) and conditioned latents of ``batches``, with the force at t (and at t+1 where the
    batches carry ``next_force``) in Newtons: as the shards hold it where the batches carry it so
    (``ordered_batches(..., stored=PHYSICAL_KEYS)``), else restored from the standardised batch.

    The model runs in eval mode under no_grad; its previous mode is restored. Raises
    ``MissingForce`` when a batch has no ``"force"``.
    """
    was_training = model.training
    model.eval()
    norm, device = model.normalization(), model.device
    parts: dict[str, list[np.ndarray]] = {k: [] for k in (*LATENT_FIELDS, "next_force")}
    try:
        for batch in batches:
            if "force" not in batch:
                raise MissingForce("the batches carry no 'force': add it to the data module's keys")
            on_device = {k: v.to(device) if torch.is_tensor(v) else v for k, v in batch.items()}
            encoded, conditioned = model.model.latents(on_device)
            n = len(encoded)
            parts["encoded"].append(encoded.float().cpu().numpy())
            parts["conditioned"].append(conditioned.float().cpu().numpy())
            for key in (k for k in PHYSICAL_KEYS if k in batch):
                force = batch.get(stored_key(key))
                if force is None:
                    force = norm.destandardize("force", on_device[key])
                parts[key].append(force.float().cpu().numpy())
            for key in ("episode", "step"):
                value = batch.get(key)
                if torch.is_tensor(value):
                    value = value.cpu()
                parts[key].append(np.full(n, -1) if value is None else np.asarray(value))
            if progress is not None:
                progress.update(n)
    finally:
        model.train(was_training)
    if not parts["encoded"]:
        raise ValueError("no samples to analyse: the split is empty")
    next_force = np.concatenate(parts["next_force"]) if len(parts["next_force"]) == len(parts["force"]) else None
    return Latents(*(np.concatenate(parts[k]) for k in LATENT_FIELDS), next_force=next_force)


def check_mi_force(force: str) -> None:
    """Check the force Table 1's MI relates the latents to: a key of the latents' force (``PHYSICAL_KEYS``).

    Args:
        force: ``force`` (at t) or ``next_force`` (at t+1).

    Raises:
        ValueError: any other name, in one line naming the two.
    """
    if force not in PHYSICAL_KEYS:
        raise ValueError(f"mi.force must be force (at t) or next_force, got {force!r}")


def checkpoint_mi(ckpt_path: str | Path, split: str = "test", max_samples: int | None = 1000,
                  force_summary: str = "total", force: str = "force", seed: int = 0, batch_size: int = 256) -> dict:
    """Table 1's cell pair for one checkpoint: MI(distance from centroid, force), encoded and conditioned.

    The first ``max_samples`` of ``split`` in their fixed order, as `vtp analyze latent` reads them;
    ``force``: the force at t (``force``) or at t+1 (``next_force``).
    """
    from vtp.analysis.latent import mi_table

    check_mi_force(force)
    checkpoint = read_checkpoint(ckpt_path)
    model = load_model(ckpt_path, checkpoint)
    dm = load_datamodule(ckpt_path, num_workers=0, checkpoint=checkpoint)
    batches = ordered_batches(dm, split, analysis_keys(model, [force]), norm=model_normalization(model),
                              batch_size=batch_size, max_samples=max_samples, stored=PHYSICAL_KEYS)
    latents = collect_latents(model, batches)
    result = mi_table(latents.encoded, latents.conditioned, getattr(latents, force), how=force_summary, seed=seed)
    return {**result, "split": split, "force": force}
