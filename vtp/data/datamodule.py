"""Stream the shards of a `vtp data` folder into standardised tensors for the model.

Train: shards and samples shuffled, in a new order each epoch; each DDP rank and loader worker reads
its own shards, and every rank yields the same number of samples (it cycles its shards), so that DDP
never waits on a rank that ran dry. Val and test: finite, in a fixed order, never shuffled.

The trainer's loaders yield batches in the stored dtypes (uint8 images, float16 flow), a quarter of
the bytes to pass between processes and to copy to the GPU; ``on_after_batch_transfer`` standardises
them on the device. ``split_loader`` (the analysis tools, no trainer) yields them standardised.
"""

from __future__ import annotations

import functools
import random
from collections.abc import Callable, Iterator
from pathlib import Path

import lightning.pytorch as pl
import numpy as np
import torch
from torch.utils.data import DataLoader, IterableDataset, default_collate, get_worker_info

from vtp.core.schema import READABLE_SCHEMA_VERSIONS, SPLITS, parse_sample_key
from vtp.data import velocity
from vtp.data.integrity import ManifestError, read_manifest, value_problem
from vtp.data.memory import MemoryBatches, next_step_values, rank_and_world, stack_samples
from vtp.data.normalization import Normalization
from vtp.data.shard_reader import NpyDecoder, ShardFormatError, read_samples

# model-side key -> (file in the shard, normalisation statistics, image?)
FIELDS = {
    "vision": ("rgb.npy", "vision", True),
    "next_vision": ("next_rgb.npy", "vision", True),
    "proprio": ("proprio.npy", "proprio", False),
    "next_proprio": ("next_proprio.npy", "proprio", False),
    "force": ("force.npy", "force", False),
    "next_force": ("next_force.npy", "force", False),
    "action": ("action.npy", "action", False),
    "flow": ("flow.npy", "flow", True),
    # schema 2, the contact partner: the boxes' part of the force (N, force's statistics); the contact metrics
    # split by partner with them. object_distance: each link's distance to the nearest box at t (m, over its
    # clip), a training target only (PerceptionModule's distance_weight)
    "object_force": ("object_force.npy", "force", False),
    "next_object_force": ("next_object_force.npy", "force", False),
    "object_distance": ("object_distance.npy", "distance", False),
    # derived in memory (in_memory splits only) from object_distance.npy of the episode's next step: each link's
    # distance to the nearest box at t+1, NaN at an episode's last step (PerceptionModule's next_distance_weight)
    "next_object_distance": ("object_distance.npy", "distance", False),
    # derived from proprio.npy of this and the previous step (vtp.data.velocity)
    "velocity": (velocity.SOURCE, "velocity", False),
}
INPUT_KEYS = {"vision": ["vision"], "proprio": ["proprio"], "velocity": ["velocity"], "force": ["force"]}
# outputs need their target, and the current value for the persistence baseline
OUTPUT_KEYS = {"proprio": ["next_proprio", "proprio"], "force": ["next_force", "force"], "flow": ["flow"]}
# keys an output also takes where the dataset holds them (schema 2): the contact metrics by partner
PARTNER_KEYS = {"force": ["object_force", "next_object_force"]}
# keys derived from the same key of the episode's next step (vtp.data.memory.next_step_values): key -> source key
NEXT_STEP_KEYS = {"next_object_distance": "object_distance"}


class CorruptShardError(RuntimeError):
    """A shard on disk cannot be read: truncated, overwritten, or not in the sample schema."""


class NonFiniteSampleError(CorruptShardError, FloatingPointError):
    """A sample holds a NaN, an infinity or an absurd magnitude: the loader stops before the loss does."""


def keys_for(inputs: list[str] | None, outputs: list[str] | None, available=None, extra=()) -> list[str]:
    """The batch keys a model of these modalities needs, and its ``extra`` ones (training targets beside the
    outputs); ``available``: the file names the dataset holds (dataset.json's ``keys``), which adds the
    partner keys of schema 2 where it has them. No modalities: every key the dataset holds."""
    def held(key: str) -> bool:
        return available is not None and FIELDS[key][0] in available

    if inputs is None or outputs is None:
        partner = {k for ks in PARTNER_KEYS.values() for k in ks}
        return [k for k in FIELDS if (k not in partner or held(k)) and k not in NEXT_STEP_KEYS]
    keys = {"action"}
    for m in inputs:
        keys.update(INPUT_KEYS[m])
    for m in outputs:
        keys.update(OUTPUT_KEYS[m])
        keys.update(k for k in PARTNER_KEYS.get(m, []) if held(k))
    keys.update(k for k in extra if held(k))
    return [k for k in FIELDS if k in keys]


def standardize(batch: dict, norm: Normalization) -> dict:
    """A batch in stored dtypes -> standardised float32, images channel-first; on the batch's device."""
    for key, (_, stat, image) in FIELDS.items():
        if key not in batch:
            continue
        x = batch[key].float()
        if stat == "vision":
            x = x / 255.0
        if image:  # channels-first view of channels-last memory: the layout the convolutions take as it is
            x = x.permute(0, 3, 1, 2)
            if stat == "flow":  # a target, which the metrics flatten: plain contiguous
                x = x.contiguous()
        batch[key] = norm.normalize(stat, x)
    return batch


def collate_standardized(samples: list[dict], norm: Normalization) -> dict:
    return standardize(default_collate(samples), norm)


class ShardStream(IterableDataset):
    """Samples of a list of shards, decoded (no pickle), as dicts of tensors in their stored dtypes."""

    def __init__(self, shards: list[str], keys: list[str], train: bool, samples: int, shuffle_buffer: int = 1000,
                 seed: int = 0, shard_sizes: list[int] | None = None):
        self.shards, self.keys, self.train = shards, keys, train
        # samples each shard must hold (dataset.json): one cut at a sample boundary is still a valid tar
        self.sizes = dict(zip(shards, shard_sizes)) if shard_sizes is not None else {}
        self.samples, self.shuffle_buffer, self.seed = samples, shuffle_buffer, seed
        self.epoch = 0
        self.npy = NpyDecoder()

    def _my_shards(self) -> tuple[list[str], int]:
        """This rank's and this worker's shards (disjoint), and how many samples it must yield."""
        rank, world = rank_and_world()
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
        if "velocity" not in self.keys:
            for shard in shards:
                yield from self._read(shard)
            return
        try:
            yield from velocity.with_previous(shards, self.shards, self._read)
        except ValueError as err:
            raise CorruptShardError(str(err)) from err

    def decode(self, raw: dict) -> dict:
        """One sample as tensors of their stored dtypes (uint8 images, float16 flow): cheap to pass between processes."""
        out = {}
        for key in self.keys:
            if key == "velocity":
                continue  # from proprio, below
            name = FIELDS[key][0]
            if name not in raw:
                raise CorruptShardError(f"sample {raw.get('__key__')} in {raw.get('__url__')} has no {name}")
            try:
                array = self.npy(raw[name])
            except ValueError as err:
                raise CorruptShardError(f"{name} of sample {raw['__key__']} in {raw.get('__url__')}: {err}") from err
            if array.dtype.kind == "f":
                problem = value_problem(array)
                if problem:
                    raise NonFiniteSampleError(f"{name} of sample {raw['__key__']} in {raw.get('__url__')} {problem}; "
                                               f"`vtp data verify {Path(raw.get('__url__', '.')).parent}` checks the shards")
            out[key] = torch.from_numpy(array)
        if "velocity" in self.keys:
            proprio = out["proprio"].numpy() if "proprio" in out else self.npy(raw[velocity.SOURCE])
            previous = raw[velocity.PREVIOUS]
            out["velocity"] = torch.from_numpy(proprio - self.npy(previous) if previous is not None else np.zeros_like(proprio))
        key = raw["__key__"]
        out["episode"], out["step"] = parse_sample_key(key)
        return out

    def __len__(self) -> int:
        """The samples this rank reads in a pass, which Lightning turns into the epoch's steps (the learning-rate
        schedule, the progress bar); with several loader workers each drops its own last partial batch."""
        return self.samples // rank_and_world()[1]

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


class ShardDataModule(pl.LightningDataModule):
    """The shards written by `vtp data`.

    Args:
        root: the output folder of `vtp data` (holds dataset.json and {split}-NNNNNN.tar).
        batch_size: samples per batch.
        num_workers: loader worker processes per rank.
        shuffle_buffer: samples held for shuffling in each training worker.
        keys: batch keys to decode; by default those the model's input and output modalities need.
        seed: seed of the shard and sample shuffles (combined with the epoch).
        in_memory: read each split once into memory and serve batches sliced from it, in the main process
            (``num_workers`` and ``shuffle_buffer`` then unused; every epoch a full permutation). Several times
            faster for small models; data/default needs ~0.5 GB per image modality.
        train_shards: fit on the first N training shards only (whole episodes, in stored order: a learning
            curve in data); None: all. Validation and test, and the standardisation statistics, stay the full
            dataset's.
        held_frames: training only, with ``in_memory``: each training sample's camera image is, with probability
            ``held_frame_p``, its episode's frame of 1 to this many steps earlier, as a planner's rollout holds
            the frame it starts from (vtp.data.memory); 0: off.
        held_frame_p: the probability of a held frame.
    """

    def __init__(self, root: str = "data/small", batch_size: int = 64, num_workers: int = 2,
                 shuffle_buffer: int = 1000, keys: list[str] | None = None, seed: int = 0, in_memory: bool = False,
                 train_shards: int | None = None, held_frames: int = 0, held_frame_p: float = 0.5):
        super().__init__()
        optional = (("train_shards", train_shards, 1),) if train_shards is not None else ()
        for name, value, least in (("batch_size", batch_size, 1), ("num_workers", num_workers, 0),
                                   ("shuffle_buffer", shuffle_buffer, 1), ("held_frames", held_frames, 0), *optional):
            if isinstance(value, bool) or not isinstance(value, int) or value < least:
                raise ValueError(f"ShardDataModule: {name} must be an integer >= {least}, got {value!r}")
        if not 0 <= held_frame_p <= 1:
            raise ValueError(f"ShardDataModule: held_frame_p is a probability, in [0, 1]; got {held_frame_p!r}")
        if held_frames and not in_memory:
            raise ValueError("ShardDataModule: held_frames reads each episode's earlier frames from the split in memory: "
                             "set in_memory true (--data.init_args.in_memory true)")
        self.save_hyperparameters()  # stored in checkpoints: the analysis tools find the data again
        self.root = Path(root)
        self.batch_size, self.num_workers = batch_size, num_workers
        self.shuffle_buffer, self.keys, self.seed, self.in_memory = shuffle_buffer, keys, seed, in_memory
        self._held: dict[str, dict[str, torch.Tensor]] = {}  # split -> stacked tensors (in_memory)
        self.manifest = self._read_manifest()
        available = len(self.manifest["splits"]["train"]["shards"])
        if train_shards is not None and train_shards > available:
            raise ValueError(f"ShardDataModule: train_shards {train_shards}, but {self.root} has {available} training shards")
        self.train_shards = train_shards
        self.held_frames, self.held_frame_p = held_frames, held_frame_p
        try:
            self.normalization = Normalization.from_stats(self.manifest["stats"])
        except (KeyError, TypeError, ValueError, RuntimeError) as err:
            raise ManifestError(f"{self.root / 'dataset.json'} is damaged: its statistics are unreadable ({err}); "
                                "rerun `vtp data` with the same arguments to write it again") from None

    def _read_manifest(self) -> dict:
        path = self.root / "dataset.json"
        manifest = read_manifest(self.root)  # one-line errors naming the file: missing, not JSON, keys missing
        if manifest.get("schema_version") not in READABLE_SCHEMA_VERSIONS:
            raise ValueError(f"{path}: schema version {manifest.get('schema_version')}, this vtp reads {list(READABLE_SCHEMA_VERSIONS)}")
        for split in SPLITS:
            missing = [s for s in manifest["splits"][split]["shards"] if not (self.root / s).is_file()]
            if missing:
                raise FileNotFoundError(f"{self.root}: {split} shards missing: {', '.join(missing[:5])}")
        return manifest

    def setup(self, stage: str | None = None) -> None:
        if self.keys is None:
            model = getattr(self.trainer, "lightning_module", None) if self.trainer else None
            hp = getattr(model, "hparams", {})
            self.keys = keys_for(hp.get("inputs"), hp.get("outputs"), self.manifest.get("keys"),
                                 getattr(model, "extra_batch_keys", ()))
        unknown = set(self.keys) - set(FIELDS)
        if unknown:
            raise ValueError(f"unknown batch keys {sorted(unknown)}; known: {list(FIELDS)}")
        if (derived := sorted(set(self.keys) & set(NEXT_STEP_KEYS))) and not self.in_memory:
            raise ValueError(f"ShardDataModule: {derived} come from each episode's next step, read from the split in "
                             "memory: set in_memory true (--data.init_args.in_memory true)")
        if self.held_frames and "vision" not in self.keys:
            raise ValueError(f"ShardDataModule: held_frames holds camera frames, and this run reads none (keys "
                             f"{self.keys}): leave held_frames at 0 for a model without vision")

    def _used(self, split: str) -> int:
        """How many of ``split``'s shards are used: all, or the first train_shards of train."""
        if split == "train" and self.train_shards is not None:  # at most the shards there (checked on init)
            return self.train_shards
        return len(self.manifest["splits"][split]["shards"])

    def shards(self, split: str) -> list[str]:
        return [str(self.root / s) for s in self.manifest["splits"][split]["shards"][: self._used(split)]]

    def shard_sizes(self, split: str) -> list[int]:
        return self.manifest["splits"][split]["shard_sizes"][: self._used(split)]

    def samples(self, split: str) -> int:
        return sum(self.shard_sizes(split))

    def dataset(self, split: str, keys: list[str] | None = None, ordered: bool = False) -> ShardStream:
        """The stream of ``split``: shuffled if it is train, unless ``ordered`` (stored order, finite)."""
        if self.keys is None and keys is None:
            self.setup()
        return ShardStream(self.shards(split), keys or self.keys, train=split == "train" and not ordered,
                           samples=self.samples(split), shuffle_buffer=self.shuffle_buffer, seed=self.seed,
                           shard_sizes=self.shard_sizes(split))

    def _loader(self, split: str) -> DataLoader:
        train = split == "train"
        # the epoch Lightning is about to run: `current_epoch` still reads the previous one on the first epoch of
        # a fit resumed from an end-of-epoch checkpoint (which then replayed that epoch's sample order)
        epoch_fn = (lambda: self.trainer.fit_loop.epoch_progress.current.processed) if (train and self.trainer) else (lambda: 0)
        on_gpu = self.trainer is not None and self.trainer.strategy.root_device.type == "cuda"
        if self.in_memory:
            batches = MemoryBatches(self.held(split), self.batch_size, train=train, seed=self.seed,
                                    held_frames=self.held_frames, held_frame_p=self.held_frame_p)
            return EpochLoader(batches, batch_size=None, num_workers=0, pin_memory=on_gpu, epoch_fn=epoch_fn)
        dataset = self.dataset(split)
        return EpochLoader(dataset, batch_size=self.batch_size, num_workers=self.num_workers, drop_last=train,
                           persistent_workers=False, pin_memory=on_gpu, epoch_fn=epoch_fn)

    def held(self, split: str) -> dict[str, torch.Tensor]:
        """``split`` read once, through the checked reader, into stacked tensors of the stored dtypes."""
        if split not in self._held:
            if self.keys is None:
                self.setup()
            derived = {k: NEXT_STEP_KEYS[k] for k in self.keys if k in NEXT_STEP_KEYS}
            stored = [k for k in self.keys if k not in derived] + [s for s in derived.values() if s not in self.keys]
            held = stack_samples(self.dataset(split, keys=stored, ordered=True).every_sample())
            for key, source in derived.items():
                held[key] = next_step_values(held[source], held["episode"], held["step"])
            self._held[split] = {k: held[k] for k in [*self.keys, "episode", "step"]}
        return self._held[split]

    def on_after_batch_transfer(self, batch: dict, dataloader_idx: int) -> dict:
        return standardize(batch, self.normalization)

    def split_loader(self, split: str, keys: list[str] | None = None, normalization: Normalization | None = None,
                     batch_size: int | None = None, num_workers: int = 0) -> DataLoader:
        """Every sample of ``split`` in stored order (episode, then step), for the analysis tools.

        Never shuffled, even for train; the last partial batch is kept. ``keys`` and ``normalization``
        override the module's (a checkpoint decodes with the statistics it was trained with).
        """
        stream = self.dataset(split, keys, ordered=True)
        collate = functools.partial(collate_standardized, norm=normalization or self.normalization)
        return DataLoader(stream, batch_size=batch_size or self.batch_size, num_workers=num_workers, collate_fn=collate)

    def train_dataloader(self) -> DataLoader:
        return self._loader("train")

    def val_dataloader(self) -> DataLoader:
        return self._loader("val")

    def test_dataloader(self) -> DataLoader:
        return self._loader("test")

    def predict_dataloader(self) -> DataLoader:
        return self._loader("test")
