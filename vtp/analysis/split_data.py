"""A split held in memory for the generative probes, and the model calls they share.

`SplitData` holds a split as standardised tensors in stored order (episode, then step), as the data module
yields them; `predict`, `encode`, `decode` run the CVAE over it in chunks; `physical` and `targets` bring
predictions and targets to physical units with the model's statistics. Every probe returns a `Probe`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
from matplotlib.figure import Figure
from torch import Tensor
from tqdm import tqdm

from vtp.analysis.loading import ordered_batches
from vtp.core.layout import Layout
from vtp.core.modalities import MODALITIES, TARGET_KEYS
from vtp.data.normalization import Statistics
from vtp.model.cvae import PerceptionCVAE

# batch keys every probe may read, beyond what the model needs (persistence baselines, distances to s_t)
ANALYSIS_KEYS = ("vision", "proprio", "force", "action", "next_proprio", "next_force")
DEFAULT_N_SAMPLES = (1, 2, 4, 8, 16, 32)
DEFAULT_SCALES = (0.0, 0.1, 0.5, 1.0, 2.0)


class Probe(NamedTuple):
    name: str
    numbers: dict  # JSON-serialisable
    figure: Figure


def arm_joints(layout: Layout) -> tuple[list[int], list[str], list[str]]:
    """The proprio channels the action commands (``layout.commanded``, in the action's order: q1, q2, q3 for our
    finger), their names and their units; empty where the robot's action commands no proprio channel."""
    index = list(layout.commanded)
    return index, [layout.proprio.names[i] for i in index], [layout.proprio.units[i] for i in index]


@dataclass
class SplitData:
    """(The first samples of) a split in memory: standardised tensors, in the loader's fixed order."""

    batch: dict[str, Tensor]
    episode: np.ndarray
    step: np.ndarray
    split: str = "test"

    def __len__(self) -> int:
        return len(self.episode)

    def take(self, index, keys: Sequence[str] | None = None) -> dict[str, Tensor]:
        """Rows ``index`` (a slice, or integer indices) of every key (or of ``keys``)."""
        if not isinstance(index, slice):
            index = torch.as_tensor(np.asarray(index), dtype=torch.long)
        return {k: v[index] for k, v in self.batch.items() if keys is None or k in keys}


def load_split(dm, split: str = "test", max_samples: int | None = None, progress: bool = False,
               normalization: Statistics | None = None) -> SplitData:
    """``split`` held in memory, read by the one pass of every analysis (vtp.analysis.loading.ordered_batches):
    stored order (episode, then step), standardised with ``normalization`` (the model's own:
    vtp.analysis.loading.model_normalization) or else the data's; the data module's keys."""
    if max_samples is not None and max_samples < 1:
        raise ValueError(f"max_samples must be positive, got {max_samples}")
    total = dm.samples(split) if max_samples is None else min(max_samples, dm.samples(split))
    parts: dict[str, list[Tensor]] = {}
    with tqdm(total=total, desc=f"read {split}", unit="sample", disable=not progress, leave=False) as bar:
        for batch in ordered_batches(dm, split, dm.keys, norm=normalization, max_samples=max_samples):
            for k, v in batch.items():
                parts.setdefault(k, []).append(torch.as_tensor(v))
            bar.update(len(batch["action"]))
    if not parts:
        raise ValueError(f"split {split!r} of {dm.root} is empty")
    cat = {k: torch.cat(v) for k, v in parts.items()}
    episode, step = cat.pop("episode").numpy(), cat.pop("step").numpy()
    return SplitData({k: v.float() for k, v in cat.items()}, episode, step, split)


def chunks(n: int, size: int) -> list[slice]:
    return [slice(s, min(s + size, n)) for s in range(0, n, size)]


@torch.no_grad()
def predict(cvae: PerceptionCVAE, batch: Mapping[str, Tensor], chunk: int = 256) -> dict[str, Tensor]:
    """Mean-latent predictions (standardised) of a batch, ``chunk`` samples at a time."""
    n = len(batch["action"])
    parts = [cvae({k: v[s] for k, v in batch.items()}, sample=False).predictions for s in chunks(n, chunk)]
    return {m: torch.cat([p[m] for p in parts]) for m in cvae.outputs}


@torch.no_grad()
def encode(cvae: PerceptionCVAE, batch: Mapping[str, Tensor], chunk: int = 256) -> tuple[Tensor, Tensor]:
    n = len(batch["action"])
    parts = [cvae.encode({k: v[s] for k, v in batch.items()}) for s in chunks(n, chunk)]
    return torch.cat([p[0] for p in parts]), torch.cat([p[1] for p in parts])


def residual_state(cvae: PerceptionCVAE, batch: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """What ``PerceptionCVAE.decode`` adds back for outputs predicted as a change of their input (s_t)."""
    return {m: batch[m] for m in getattr(cvae, "residual", [])}


@torch.no_grad()
def decode(cvae: PerceptionCVAE, z: Tensor, action: Tensor, batch: Mapping[str, Tensor],
           chunk: int = 256) -> dict[str, Tensor]:
    """Standardised predictions from encoded latents ``z`` conditioned on standardised ``action``; ``batch``
    holds the states at t that residual outputs are added to (the same rows as ``z``)."""
    state = residual_state(cvae, batch)
    parts = [cvae.decode(cvae.condition(z[s], action[s]), {m: v[s] for m, v in state.items()})
             for s in chunks(len(z), chunk)]
    return {m: torch.cat([p[m] for p in parts]) for m in cvae.outputs}


def physical(norm: Statistics, preds: Mapping[str, Tensor]) -> dict[str, Tensor]:
    return {m: norm.destandardize(m, p) for m, p in preds.items()}


def targets(norm: Statistics, batch: Mapping[str, Tensor], outputs: Sequence[str]) -> dict[str, Tensor]:
    """The truth at t+1 of each output modality, in physical units."""
    return {m: norm.destandardize(m, batch[TARGET_KEYS[m]]) for m in outputs}


def rmse(a: Tensor, b: Tensor | float = 0.0) -> float:
    """RMSE over every element (the convention of the model's own RMSE metric)."""
    return float(torch.sqrt(torch.mean(torch.square(a.double() - (b.double() if torch.is_tensor(b) else b)))))


def input_state(norm: Statistics, batch: Mapping[str, Tensor], m: str) -> Tensor:
    """s_t for an output modality in physical units, what persistence predicts; zero (no motion) for one with no
    value at t (flow)."""
    if MODALITIES[m].persistence_key is None:
        return torch.zeros(())
    return norm.destandardize(m, batch[m])


def default_examples(data: SplitData, norm: Statistics, n: int = 2, seed: int = 0) -> list[int]:
    """Samples for the panels: the one with the largest total force at t+1, then seeded random others."""
    total = norm.destandardize("force", data.batch["next_force"]).sum(dim=1)
    first = int(total.argmax())
    rest = [i for i in np.random.default_rng(seed).permutation(len(data)).tolist() if i != first]
    return [first, *rest[: max(0, n - 1)]]


def model_label(module) -> str:
    return f"latent {module.network.latent_dim}"
