"""A split held in memory, served as whole batches sliced from stacked tensors.

For models whose training step is cheap (proprioception MLPs; small CNNs on 64x64 images) the shard
stream's per-sample decode, collate and inter-process hand-over cost more than the step itself. Read
once (through the same checked reader: counts, values), a split of data/default takes ~15 MB without
images and ~0.5 GB with them; each batch is then one indexing per key, in the main process.

Held frames (``held_frames``, training only): a model that plans holds the camera frame of the step it
plans from while it feeds its predicted proprioception back (vtp.control.models.LearnedModel), so from the
second step of a rollout on its image shows the finger where it was, not where it is. Trained on frames
that always match the proprioception, the model may read the finger's pose off the image, and its rollouts
then do not see the finger move. With ``held_frames`` K, each training sample's camera image is, with
probability ``held_frame_p``, its episode's frame of 1 to K steps earlier (uniform; fewer where the episode
has not run that long), and everything else its own: the pose then has to come from proprioception and
the boxes from the image, as in a rollout (measured: docs/results/control/foresight).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

import torch
from torch import Tensor
from torch.utils.data import IterableDataset


def rank_and_world() -> tuple[int, int]:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def stack_samples(samples: Iterable[dict]) -> dict[str, Tensor]:
    """Per key, the samples' tensors stacked along a new first dimension (stored dtypes kept)."""
    columns: dict[str, list] = {}
    for sample in samples:
        for key, value in sample.items():
            columns.setdefault(key, []).append(value)
    return {k: torch.stack(v) if isinstance(v[0], Tensor) else torch.as_tensor(v) for k, v in columns.items()}


def next_step_values(values: Tensor, episode: Tensor, step: Tensor) -> Tensor:
    """Each row's ``values`` at its episode's next step, found among the split's rows in any order; NaN where
    the split has no next step (an episode's last)."""
    key = episode.long() * (int(step.max()) + 2) + step.long()
    order = torch.argsort(key)
    at = torch.searchsorted(key[order], key + 1).clamp(max=len(key) - 1)
    found = key[order][at] == key + 1
    out = torch.full(values.shape, float("nan"), dtype=values.dtype)
    out[found] = values[order[at[found]]]
    return out


class MemoryBatches(IterableDataset):
    """Batches of a split in memory: a new permutation each epoch (train), else the stored order.

    Each DDP rank takes every world-th sample of the permutation, cut to the same count on every rank.
    The epoch is set from outside before each pass (``EpochLoader``), as for the shard stream.
    """

    def __init__(self, tensors: dict[str, Tensor], batch_size: int, train: bool, seed: int = 0,
                 held_frames: int = 0, held_frame_p: float = 0.5):
        self.tensors, self.batch_size, self.train, self.seed = tensors, batch_size, train, seed
        self.held_frames = held_frames if train else 0
        self.held_frame_p = held_frame_p
        self.epoch = 0
        self.n = len(next(iter(tensors.values())))
        if self.held_frames:
            if "vision" not in tensors:
                raise ValueError(f"held_frames holds camera frames: these batches have none ({sorted(tensors)})")
            self._require_stored_order()

    def _require_stored_order(self) -> None:
        """Held frames read an episode's earlier frames some rows before: every sample past its episode's first
        step must follow its previous step."""
        episode, step = self.tensors["episode"], self.tensors["step"]
        later = step[1:] > 0
        follows = (episode[1:] == episode[:-1]) & (step[1:] == step[:-1] + 1)
        if bool(step[0] > 0) or not bool(follows[later].all()):
            raise ValueError("held frames need the split in stored order, each episode's steps one after another")

    def _indices(self) -> Tensor:
        rank, world = rank_and_world()
        if not self.train:
            return torch.arange(rank, self.n, world)
        generator = torch.Generator().manual_seed(self.seed * 100_003 + self.epoch)
        order = torch.randperm(self.n, generator=generator)
        return order[rank::world][: self.n // world]

    def __len__(self) -> int:
        rank, world = rank_and_world()
        if self.train:  # the count _indices() keeps, without drawing the permutation
            return self.n // world // self.batch_size
        return -(-len(range(rank, self.n, world)) // self.batch_size)

    def __iter__(self) -> Iterator[dict[str, Tensor]]:
        index = self._indices()
        stop = len(index) - len(index) % self.batch_size if self.train else len(index)  # train drops the last partial
        generator = torch.Generator().manual_seed((self.seed * 100_003 + self.epoch) * 2 + 1)  # not the permutation's
        for start in range(0, stop, self.batch_size):
            rows = index[start : start + self.batch_size]
            batch = {k: t[rows] for k, t in self.tensors.items()}
            if self.held_frames:
                batch["vision"] = self.tensors["vision"][self._earlier(rows, generator)]
            yield batch

    def _earlier(self, rows: Tensor, generator: torch.Generator) -> Tensor:
        """The rows whose frame each sample of ``rows`` shows: its own, or (with probability held_frame_p) its
        episode's from 1 to held_frames steps earlier. The split is in stored order (episode, then step; checked
        once, on construction), so that frame lies ``lag`` rows before, where the episode has run ``lag`` steps."""
        lag = torch.randint(1, self.held_frames + 1, rows.shape, generator=generator)
        lag = torch.minimum(lag, self.tensors["step"][rows])  # an episode's first steps have fewer frames behind them
        held = torch.rand(rows.shape, generator=generator) < self.held_frame_p
        return rows - torch.where(held, lag, torch.zeros_like(lag))
