"""A split held in memory, served as whole batches sliced from stacked tensors.

For models whose training step is cheap (proprioception MLPs; small CNNs on 64x64 images) the shard
stream's per-sample decode, collate and inter-process hand-over cost more than the step itself. Read
once (through the same checked reader: counts, values), a split of data/default takes ~15 MB without
images and ~0.5 GB with them; each batch is then one indexing per key, in the main process.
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


class MemoryBatches(IterableDataset):
    """Batches of a split in memory: a new permutation each epoch (train), else the stored order.

    Each DDP rank takes every world-th sample of the permutation, cut to the same count on every rank.
    The epoch is set from outside before each pass (``EpochLoader``), as for the shard stream.
    """

    def __init__(self, tensors: dict[str, Tensor], batch_size: int, train: bool, seed: int = 0):
        self.tensors, self.batch_size, self.train, self.seed = tensors, batch_size, train, seed
        self.epoch = 0
        self.n = len(next(iter(tensors.values())))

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
        for start in range(0, stop, self.batch_size):
            rows = index[start : start + self.batch_size]
            yield {k: t[rows] for k, t in self.tensors.items()}
