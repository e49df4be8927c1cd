"""The shards of a `vtp data` folder as a LightningDataModule of standardised tensors.

The trainer's loaders (vtp.data.stream) yield batches in the stored dtypes; ``on_after_batch_transfer``
standardises them on the device. ``split_loader`` (the analysis tools, no trainer) yields them standardised.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import lightning.pytorch as pl
import torch
from torch.utils.data import DataLoader

from vtp.core.filenames import DATASET_MANIFEST
from vtp.core.layout import LayoutError
from vtp.core.modalities import BATCH_KEYS, NEXT_STEP_KEYS, keys_for
from vtp.core.schema import SPLITS, refused_schema
from vtp.data.dataset_layout import layout_of
from vtp.data.integrity import ManifestError, read_manifest, sha256_file
from vtp.data.memory import MemoryBatches, next_step_values, stack_samples
from vtp.data.normalization import Statistics, collate_standardized
from vtp.data.stream import CorruptShardError, EpochLoader, NonFiniteSampleError, ShardStream

__all__ = ["CorruptShardError", "NonFiniteSampleError", "ShardDataModule"]

# the splits each Lightning stage reads, whose shards are hashed before it starts
STAGE_SPLITS = {"fit": ("train", "val"), "validate": ("val",), "test": ("test",), "predict": ("test",)}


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
        verify: before a fit, validation, test or prediction, check the sha256 of each shard the stage reads
            against the one dataset.json recorded when it was written (as `vtp data verify` does), and refuse a
            damaged shard by name; false skips the check (docs/results/benchmarks.md: what it costs).

    Raises:
        ManifestError: a dataset.json missing, unreadable or damaged (vtp.data.integrity).
        FileNotFoundError: a shard dataset.json lists that is not there.
        ValueError: an argument out of its range, a schema version this vtp cannot read, or more training
            shards asked for than the dataset has.
    """

    def __init__(self, root: str = "data/small", batch_size: int = 64, num_workers: int = 2,
                 shuffle_buffer: int = 1000, keys: list[str] | None = None, seed: int = 0, in_memory: bool = False,
                 train_shards: int | None = None, held_frames: int = 0, held_frame_p: float = 0.5,
                 verify: bool = True):
        super().__init__()
        optional = (("train_shards", train_shards, 1),) if train_shards is not None else ()
        for name, value, least in (("batch_size", batch_size, 1), ("num_workers", num_workers, 0),
                                   ("shuffle_buffer", shuffle_buffer, 1), ("held_frames", held_frames, 0), *optional):
            if isinstance(value, bool) or not isinstance(value, int) or value < least:
                raise ValueError(f"ShardDataModule: {name} must be an integer >= {least}, got {value!r}")
        if not 0 <= held_frame_p <= 1:
            raise ValueError(f"ShardDataModule: held_frame_p is a probability, in [0, 1]; got {held_frame_p!r}")
        if held_frames and not in_memory:
            raise ValueError("ShardDataModule: held_frames reads each episode's earlier frames from the split in "
                             "memory: set in_memory true (--data.init_args.in_memory true)")
        self.save_hyperparameters()  # stored in checkpoints: the analysis tools find the data again
        self.root = Path(root)
        self.batch_size, self.num_workers = batch_size, num_workers
        self.shuffle_buffer, self.keys, self.seed, self.in_memory = shuffle_buffer, keys, seed, in_memory
        self._held: dict[str, dict[str, torch.Tensor]] = {}  # split -> stacked tensors (in_memory)
        self.manifest = self._read_manifest()
        try:
            self.layout = layout_of(self.manifest, str(self.root / DATASET_MANIFEST))  # the robot: its sizes
        except LayoutError as err:
            raise ManifestError(str(err)) from None
        available = len(self.manifest["splits"]["train"]["shards"])
        if train_shards is not None and train_shards > available:
            raise ValueError(f"ShardDataModule: train_shards {train_shards}, but {self.root} has {available} "
                             "training shards")
        self.train_shards = train_shards
        self.held_frames, self.held_frame_p = held_frames, held_frame_p
        self.verify, self._verified = verify, set()
        try:  # the one set of statistics: the batches', and the model's (vtp fit links it to the model)
            self.statistics = Statistics(self.layout, self.manifest["stats"])
        except (KeyError, TypeError, ValueError, RuntimeError) as err:
            raise ManifestError(f"{self.root / DATASET_MANIFEST} is damaged: its statistics are unreadable ({err}); "
                                "rerun `vtp data` with the same arguments to write it again") from None

    def _read_manifest(self) -> dict:
        path = self.root / DATASET_MANIFEST
        manifest = read_manifest(self.root)  # one-line errors naming the file: missing, not JSON, keys missing
        if refusal := refused_schema(manifest.get("schema_version"), str(path)):
            raise ValueError(refusal)
        for split in SPLITS:
            missing = [s for s in manifest["splits"][split]["shards"] if not (self.root / s).is_file()]
            if missing:
                raise FileNotFoundError(f"{self.root}: {split} shards missing: {', '.join(missing[:5])}")
        return manifest

    def setup(self, stage: str | None = None) -> None:
        """Lightning's hook before a stage: check the shards the stage reads (``verify``) and the batch keys,
        refusing keys the dataset does not hold. ``keys`` None: every key the dataset holds (`vtp fit` gives the
        model's, vtp.model.module.PerceptionModule.batch_keys, when it builds the two).

        Args:
            stage: Lightning's stage (fit, validate, test, predict); None: no shards are hashed.

        Raises:
            CorruptShardError: a shard whose sha256 is not the one dataset.json recorded.
            ValueError: batch keys unknown or not in the dataset, or options that need ``in_memory``.
        """
        if self.verify and stage in STAGE_SPLITS:
            self.check_hashes(STAGE_SPLITS[stage])
        if self.keys is None:
            self.keys = keys_for(None, None, self.manifest.get("keys"))
        unknown = set(self.keys) - set(BATCH_KEYS)
        if unknown:
            raise ValueError(f"unknown batch keys {sorted(unknown)}; known: {list(BATCH_KEYS)}")
        self._check_held(self.keys)
        if (derived := sorted(set(self.keys) & set(NEXT_STEP_KEYS))) and not self.in_memory:
            raise ValueError(f"ShardDataModule: {derived} come from each episode's next step, read from the split in "
                             "memory: set in_memory true (--data.init_args.in_memory true)")
        if self.held_frames and "vision" not in self.keys:
            raise ValueError(f"ShardDataModule: held_frames holds camera frames, and this run reads none (keys "
                             f"{self.keys}): leave held_frames at 0 for a model without vision")

    def _check_held(self, keys: list[str]) -> None:
        """Refuse batch keys whose files the dataset does not hold (a sensor the robot lacks), naming them."""
        held = set(self.manifest.get("keys") or self.layout.sample_keys())
        if missing := [k for k in keys if BATCH_KEYS[k].file not in held]:
            files = sorted({BATCH_KEYS[k].file for k in missing})
            raise ValueError(f"{self.root} holds no {', '.join(files)} ({self.layout.describe()}): batch keys "
                             f"{missing} need it; choose modalities this robot's data hold, "
                             f"{[m for m in self.layout.modalities if m != 'action']}")

    def check_hashes(self, splits: tuple[str, ...]) -> None:
        """Hash each shard of ``splits`` that this module reads (once per module).

        Args:
            splits: the splits to check (train, val, test).

        Raises:
            CorruptShardError: naming the first shard whose sha256 is not the one dataset.json recorded.
        """
        todo = [(split, i) for split in splits if split not in self._verified for i in range(self._used(split))]
        if not todo:
            return
        splits = self.manifest["splits"]
        jobs = [(self.root / splits[split]["shards"][i], splits[split]["shard_sha256"][i]) for split, i in todo]
        with ThreadPoolExecutor(max_workers=max(1, min(4, os.cpu_count() or 1))) as pool:  # hashlib frees the GIL
            hashes = list(pool.map(sha256_file, [path for path, _ in jobs]))
        for (path, recorded), found in zip(jobs, hashes):
            if found != recorded:
                raise CorruptShardError(
                    f"shard {path}: its sha256 differs from the one {DATASET_MANIFEST} recorded when it was written "
                    f"(damaged); rerun `vtp data` with the same arguments to replace it, `vtp data verify {self.root}` "
                    "checks every shard, --data.init_args.verify false skips this check")
        self._verified.update(splits)

    def _used(self, split: str) -> int:
        """How many of ``split``'s shards are used: all, or the first train_shards of train."""
        if split == "train" and self.train_shards is not None:  # at most the shards there (checked on init)
            return self.train_shards
        return len(self.manifest["splits"][split]["shards"])

    def shards(self, split: str) -> list[str]:
        """The paths of the shards of ``split`` this module reads.

        Args:
            split: train, val or test.

        Returns:
            The shard files, in stored order (the first ``train_shards`` of train).
        """
        return [str(self.root / s) for s in self.manifest["splits"][split]["shards"][: self._used(split)]]

    def shard_sizes(self, split: str) -> list[int]:
        """The number of samples of each shard of ``split`` this module reads.

        Args:
            split: train, val or test.

        Returns:
            One count per shard, as dataset.json records them.
        """
        return self.manifest["splits"][split]["shard_sizes"][: self._used(split)]

    def samples(self, split: str) -> int:
        """The number of samples of ``split`` this module reads.

        Args:
            split: train, val or test.

        Returns:
            The sum of its shards' sizes.
        """
        return sum(self.shard_sizes(split))

    def dataset(self, split: str, keys: list[str] | None = None, ordered: bool = False) -> ShardStream:
        """The samples of ``split`` as a stream of the stored dtypes.

        Args:
            split: train, val or test.
            keys: the batch keys to decode; None: the module's.
            ordered: stored order, once through, every shard in every DDP rank; False: train is shuffled, and
                each rank reads its own shards.

        Returns:
            The split's stream.
        """
        if self.keys is None and keys is None:
            self.setup()
        return ShardStream(self.shards(split), keys or self.keys, train=split == "train" and not ordered,
                           samples=self.samples(split), shuffle_buffer=self.shuffle_buffer, seed=self.seed,
                           shard_sizes=self.shard_sizes(split), every_rank=ordered)

    def _loader(self, split: str) -> DataLoader:
        train = split == "train"
        # the epoch Lightning is about to run: `current_epoch` still reads the previous one on the first epoch of
        # a fit resumed from an end-of-epoch checkpoint (which then replayed that epoch's sample order)
        epoch_fn = ((lambda: self.trainer.fit_loop.epoch_progress.current.processed) if (train and self.trainer)
                    else (lambda: 0))
        on_gpu = self.trainer is not None and self.trainer.strategy.root_device.type == "cuda"
        if self.in_memory:
            batches = MemoryBatches(self.held(split), self.batch_size, train=train, seed=self.seed,
                                    held_frames=self.held_frames, held_frame_p=self.held_frame_p)
            return EpochLoader(batches, batch_size=None, num_workers=0, pin_memory=on_gpu, epoch_fn=epoch_fn)
        dataset = self.dataset(split)
        return EpochLoader(dataset, batch_size=self.batch_size, num_workers=self.num_workers, drop_last=train,
                           persistent_workers=False, pin_memory=on_gpu, epoch_fn=epoch_fn)

    def held(self, split: str) -> dict[str, torch.Tensor]:
        """``split`` read once, through the checked reader, into stacked tensors of the stored dtypes.

        Args:
            split: train, val or test.

        Returns:
            Batch key -> the split's stacked samples, with each sample's episode and step.
        """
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
        """Lightning's hook once a batch is on the device: standardise it there.

        Args:
            batch: the loader's batch, in the stored dtypes.
            dataloader_idx: the loader's index.

        Returns:
            The batch in standardised float tensors.
        """
        return self.statistics.standardize_batch(batch)

    @property
    def normalization(self) -> Statistics:
        """The dataset's statistics, by the name the analysis tools read them."""
        return self.statistics

    def split_loader(self, split: str, keys: list[str] | None = None, normalization: Statistics | None = None,
                     batch_size: int | None = None, num_workers: int = 0, stored: Sequence[str] = ()) -> DataLoader:
        """Every sample of ``split`` in stored order (episode, then step), for the analysis tools.

        Never shuffled, even for train; the last partial batch is kept.

        Args:
            split: train, val or test.
            keys: the batch keys to decode; None: the module's.
            normalization: the statistics to standardise with (a checkpoint's own); None: the dataset's.
            batch_size: samples per batch; None: the module's.
            num_workers: loader worker processes.
            stored: keys whose values the batches also carry as the shards hold them
                (vtp.data.normalization.stored_key): physical values, exact.

        Returns:
            A loader of standardised batches.
        """
        stream = self.dataset(split, keys, ordered=True)
        collate = functools.partial(collate_standardized, norm=normalization or self.statistics, stored=tuple(stored))
        return DataLoader(stream, batch_size=batch_size or self.batch_size, num_workers=num_workers, collate_fn=collate)

    def train_dataloader(self) -> DataLoader:
        """The training loader: shuffled shards and samples (or batches from memory), reseeded each epoch.

        Returns:
            A loader of batches in the stored dtypes (standardised on the device).
        """
        return self._loader("train")

    def val_dataloader(self) -> DataLoader:
        """The validation loader, in stored order.

        Returns:
            A loader of batches in the stored dtypes (standardised on the device).
        """
        return self._loader("val")

    def test_dataloader(self) -> DataLoader:
        """The test loader, in stored order.

        Returns:
            A loader of batches in the stored dtypes (standardised on the device).
        """
        return self._loader("test")

    def predict_dataloader(self) -> DataLoader:
        """The loader `vtp predict` reads: the test split, in stored order.

        Returns:
            A loader of batches in the stored dtypes (standardised on the device).
        """
        return self._loader("test")
