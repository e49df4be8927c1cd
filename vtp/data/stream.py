"""A list of shards as a stream of decoded samples: what the data module's loaders read.

Train: shards and samples shuffled, in a new order each epoch; each DDP rank and loader worker reads
its own shards, and every rank yields the same number of samples (it cycles its shards), so that DDP
never waits on a rank that ran dry. Val and test: finite, in a fixed order, never shuffled. Samples come
in their stored dtypes (uint8 images, float16 flow), a quarter of the bytes to pass between processes.
"""

from __future__ import annotations

import random
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, IterableDataset, get_worker_info

from vtp.core.modalities import BATCH_KEYS, PREVIOUS_STEP_KEYS
from vtp.core.schema import parse_sample_key
from vtp.data import velocity
from vtp.data.integrity import value_problem
from vtp.data.memory import rank_and_world
from vtp.data.shard_reader import NpyDecoder, ShardFormatError, read_samples


class CorruptShardError(RuntimeError):
    """A shard on disk cannot be read: truncated, overwritten, or not in the sample schema."""


class NonFiniteSampleError(CorruptShardError, FloatingPointError):
    """A sample holds a NaN, an infinity or an absurd magnitude: the loader stops before the loss does."""


class ShardStream(IterableDataset):
    """Samples of a list of shards, decoded (no pickle), as dicts of tensors in their stored dtypes; ``every_rank``:
    each DDP rank reads every shard (the analysis tools' whole-split passes), not its own share."""

    def __init__(self, shards: list[str], keys: list[str], train: bool, samples: int, shuffle_buffer: int = 1000,
                 seed: int = 0, shard_sizes: list[int] | None = None, every_rank: bool = False):
        self.shards, self.keys, self.train, self.every_rank = shards, keys, train, every_rank
        self.derived = [k for k in keys if k in PREVIOUS_STEP_KEYS]  # changes since the previous step (velocity)
        # samples each shard must hold (dataset.json): one cut at a sample boundary is still a valid tar
        self.sizes = dict(zip(shards, shard_sizes)) if shard_sizes is not None else {}
        self.samples, self.shuffle_buffer, self.seed = samples, shuffle_buffer, seed
        self.epoch = 0
        self.npy = NpyDecoder()

    def _my_shards(self) -> tuple[list[str], int]:
        """This rank's and this worker's shards (disjoint), and how many samples it must yield."""
        rank, world = (0, 1) if self.every_rank else rank_and_world()
        info = get_worker_info()
        worker, workers = (info.id, info.num_workers) if info else (0, 1)
        shards = list(self.shards)
        if self.train:  # the same permutation on every rank, new each epoch; then split
            random.Random(self.seed * 100_003 + self.epoch).shuffle(shards)
        mine = shards[rank::world][worker::workers]
        if self.train and not mine:
            raise RuntimeError(
                f"{len(self.shards)} training shards cannot feed {world} rank(s) x {workers} loader worker(s); "
                "regenerate the data with a larger `min_shards` or use fewer workers"
            )
        return mine, self.samples // (world * workers)

    def _read(self, shard: str) -> Iterator[dict]:
        try:
            yield from read_samples(shard, self.sizes.get(shard))
        except (OSError, ShardFormatError) as err:
            root = Path(shard).parent
            raise CorruptShardError(
                f"shard {shard} cannot be read ({err}); rerun `vtp data` with the same arguments to replace "
                f"it (finished shards are kept), or `vtp data verify {root}` to check every shard"
            ) from err

    def _samples(self, shards: list[str]) -> Iterator[dict]:
        if not self.derived:
            for shard in shards:
                yield from self._read(shard)
            return
        try:
            yield from velocity.with_previous(shards, self.shards, self._read, velocity.sources(self.derived))
        except ValueError as err:
            raise CorruptShardError(str(err)) from err

    def decode(self, raw: dict) -> dict:
        """One sample as tensors of their stored dtypes (uint8 images, float16 flow): cheap to pass between
        processes."""
        out = {}
        for key in self.keys:
            if key in self.derived:
                continue  # from its source, below
            name = BATCH_KEYS[key].file
            if name not in raw:
                raise CorruptShardError(f"sample {raw.get('__key__')} in {raw.get('__url__')} has no {name}")
            try:
                array = self.npy(raw[name])
            except ValueError as err:
                raise CorruptShardError(f"{name} of sample {raw['__key__']} in {raw.get('__url__')}: {err}") from err
            if array.dtype.kind == "f":
                problem = value_problem(array)
                if problem:
                    folder = Path(raw.get('__url__', '.')).parent
                    raise NonFiniteSampleError(f"{name} of sample {raw['__key__']} in {raw.get('__url__')} {problem}; "
                                               f"`vtp data verify {folder}` checks the shards")
            out[key] = torch.from_numpy(array)
        for key in self.derived:
            source, file = PREVIOUS_STEP_KEYS[key], BATCH_KEYS[key].file
            now = out[source].numpy() if source in out else self.npy(raw[file])
            previous = raw[velocity.previous_field(file)]
            out[key] = torch.from_numpy(now - self.npy(previous) if previous is not None else np.zeros_like(now))
        key = raw["__key__"]
        out["episode"], out["step"] = parse_sample_key(key)
        return out

    def __len__(self) -> int:
        """The samples this rank reads in a pass, which Lightning turns into the epoch's steps (the learning-rate
        schedule, the progress bar); with several loader workers each drops its own last partial batch."""
        return self.samples // (1 if self.every_rank else rank_and_world()[1])

    def every_sample(self) -> Iterator[dict]:
        """Every sample of every shard in stored order, decoded, whatever this process's rank and worker."""
        for raw in self._samples(self.shards):
            yield self.decode(raw)

    def __iter__(self) -> Iterator[dict]:
        shards, quota = self._my_shards()
        if not self.train:
            for raw in self._samples(shards):
                yield self.decode(raw)
            return
        rank, _ = rank_and_world()
        info = get_worker_info()
        rng = random.Random(hash((self.seed, self.epoch, rank, info.id if info else 0)))
        emitted = 0
        while True:  # passes over this worker's shards, cycled until its quota is met
            buffer: list[dict] = []
            for raw in self._samples(shards):
                buffer.append(raw)
                if len(buffer) >= self.shuffle_buffer:
                    yield self.decode(buffer.pop(rng.randrange(len(buffer))))
                    emitted += 1
                    if emitted == quota:
                        return
            rng.shuffle(buffer)
            for raw in buffer:
                yield self.decode(raw)
                emitted += 1
                if emitted == quota:
                    return
            rng.shuffle(shards)


class EpochLoader(DataLoader):
    """A DataLoader that tells its dataset the epoch before each pass (workers get a fresh copy)."""

    def __init__(self, *args, epoch_fn: Callable[[], int], **kwargs):
        super().__init__(*args, **kwargs)
        self.epoch_fn = epoch_fn

    def __iter__(self):
        self.dataset.epoch = self.epoch_fn()
        return super().__iter__()
