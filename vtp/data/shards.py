"""The shard plan of a `vtp data` run and the writing of one shard, free of torch and webdataset.

A shard is a run of consecutive samples of one split; its samples come from the split's episodes in order
(sample i of a split is step i % steps of its episode i // steps). Each shard is written whole by one
simulation worker (``write_shard``): under a temporary name, then renamed, with its statistics and sha256
beside it in ``.parts/``. So the bytes of a shard depend on the seed and the config alone, whichever process,
worker or machine (``vtp data --part``) writes it.

The tar layout is webdataset's ``TarWriter(path, mtime=0)`` byte for byte (tests/test_parts.py checks it):
members in the order of their sorted keys, named ``{key}.{ext}``, mode 0o444, user and group "bigdata",
``.npy`` as numpy's format, ``.json`` as ``json.dumps``.
"""

from __future__ import annotations

import io
import json
import os
import tarfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.lib.format as npy_format

from vtp.core import files
from vtp.core.config import ConfigError
from vtp.core.schema import SPLITS, split_shard_name
from vtp.data.config import DataConfig
from vtp.data.integrity import sha256_file, value_problem
from vtp.data.stats import SampleStats

PARTS = ".parts"
"""The folder inside a dataset where each finished shard's record (statistics, count, sha256) is kept."""


class SimulationError(RuntimeError):
    """The simulator produced a sample that cannot be right (NaN, infinity, absurd magnitude)."""


@dataclass(frozen=True)
class Shard:
    """A run of consecutive samples of one split, written as one tar file.

    Args:
        split: train, val or test.
        index: its number within the split (its file's NNNNNN).
        start: the split's first sample in it.
        stop: one past the split's last sample in it.
    """

    split: str
    index: int
    start: int  # first sample of the split in this shard
    stop: int

    @property
    def name(self) -> str:
        """The shard's file name, ``{split}-NNNNNN.tar``."""
        return split_shard_name(self.split, self.index)


@dataclass(frozen=True)
class ShardJob:
    """What a worker needs to write one shard: the shard, the split's episodes in order, their length."""

    out: str
    shard: Shard
    episodes: tuple[int, ...]
    steps: int
    seed: int

    def pieces(self) -> list[tuple[int, int, int]]:
        """(episode, first step, stop step) of each episode this shard takes samples from, in order."""
        s, steps = self.shard, self.steps
        return [(self.episodes[i], max(s.start - i * steps, 0), min(s.stop - i * steps, steps))
                for i in range(s.start // steps, (s.stop - 1) // steps + 1)]


def split_episodes(seed: int, episodes: int, fractions: dict[str, float]) -> dict[str, list[int]]:
    """Assign whole episodes to splits (never samples), reproducibly from the seed.

    Args:
        seed: the dataset's seed (a data config's ``seed``).
        episodes: how many episodes, numbered from 0.
        fractions: the share of the episodes in train, val and test (a data config's ``split_fractions``).

    Returns:
        Split (train, val, test) -> its episode indices, ascending.

    Raises:
        ConfigError: too few episodes to leave one for training.
    """
    order = np.random.default_rng(np.random.SeedSequence([seed, 2**31])).permutation(episodes)
    counts = {s: max(1, int(round(fractions[s] * episodes))) for s in ("val", "test")}
    counts["train"] = episodes - counts["val"] - counts["test"]
    if counts["train"] < 1:
        raise ConfigError(f"config key 'episodes': {episodes} episodes leave none for training")
    out, start = {}, 0
    for split in SPLITS:
        out[split] = sorted(int(e) for e in order[start : start + counts[split]])
        start += counts[split]
    return out


def plan_shards(split: str, n_samples: int, shard_size: int, min_shards: int) -> list[Shard]:
    """Cut a split's samples into shards of about ``shard_size``, at least ``min_shards`` of them (fewer where the
    split has fewer samples), near equal in size.

    Args:
        split: train, val or test.
        n_samples: the split's samples.
        shard_size: samples per shard, approximately (a data config's ``shard_size``).
        min_shards: the fewest shards a split of enough samples gets (a data config's ``min_shards``).

    Returns:
        The split's shards, in order.
    """
    n = min(n_samples, max(min_shards, -(-n_samples // shard_size)))
    bounds = [i * n_samples // n for i in range(n + 1)]
    return [Shard(split, i, bounds[i], bounds[i + 1]) for i in range(n)]


@dataclass
class Plan:
    """Every shard of a dataset, split by split, and the episodes behind them."""

    episodes: dict[str, list[int]]
    shards: dict[str, list[Shard]]

    @classmethod
    def of(cls, cfg: DataConfig) -> Plan:
        """The plan of a `vtp data` config: its episodes split by its seed, each split's samples in shards."""
        episodes = split_episodes(cfg.seed, cfg.episodes, cfg.split_fractions)
        return cls(episodes, {s: plan_shards(s, len(episodes[s]) * cfg.steps, cfg.shard_size, cfg.min_shards)
                              for s in SPLITS})

    def all(self) -> list[Shard]:
        """Every shard: train's, then val's, then test's."""
        return [shard for split in SPLITS for shard in self.shards[split]]


def part_of(shards: list[Shard], part: tuple[int, int]) -> list[Shard]:
    """Part K of N (1-based): the K-th of N runs of consecutive shards (train, then val, then test), near
    equal in count."""
    k, n = part
    total = len(shards)
    return shards[(k - 1) * total // n : k * total // n]


# --- one shard on disk ---------------------------------------------------------------------------


def check_values(sample: dict) -> None:
    for name, value in sample.items():
        if isinstance(value, np.ndarray) and value.dtype.kind == "f":
            problem = value_problem(value)
            if problem:
                meta = sample.get("meta.json", {})
                raise SimulationError(
                    f"episode {meta.get('episode')} step {meta.get('step')}: {name} {problem}; the simulation is "
                    "unstable with this config (try a larger physics_hz, or less stiffness or damping)"
                )


def _encode(key: str, value) -> bytes:
    if isinstance(value, (bytes, bytearray, memoryview)):
        return bytes(value)
    if isinstance(value, str):
        return value.encode("utf-8")
    extension = key.rsplit(".", 1)[-1].lower()
    if extension == "npy":
        stream = io.BytesIO()
        npy_format.write_array(stream, value)
        return stream.getvalue()
    if extension == "json":
        return json.dumps(value).encode("utf-8")
    raise ValueError(f"no encoder for '{key}' (only .npy and .json are written)")


class TarShardWriter:
    """Samples (dicts with a ``__key__``) into a tar file, as webdataset's ``TarWriter(path, mtime=0)``.

    The headers are tarfile's own (``TarInfo.tobuf``, the format and encoding ``tarfile.open(mode="w|")``
    uses); header, data and padding of a sample go out in one write."""

    def __init__(self, path: str | Path):
        self.file = open(path, "wb")
        self.offset = 0

    def write(self, sample: dict) -> None:
        key, blocks = sample["__key__"], []
        for name in sorted(sample):
            if name.startswith("_"):
                continue
            data = _encode(name, sample[name])
            info = tarfile.TarInfo(f"{key}.{name}")
            info.size, info.mtime, info.mode, info.uname, info.gname = len(data), 0, 0o444, "bigdata", "bigdata"
            blocks += [info.tobuf(tarfile.DEFAULT_FORMAT, tarfile.ENCODING, "surrogateescape"), data,
                       bytes(-len(data) % tarfile.BLOCKSIZE)]
        record = b"".join(blocks)
        self.file.write(record)
        self.offset += len(record)

    def close(self) -> None:
        end = self.offset + 2 * tarfile.BLOCKSIZE  # two zero blocks, then zeros up to a whole record
        self.file.write(bytes(2 * tarfile.BLOCKSIZE + (-end % tarfile.RECORDSIZE)))
        self.file.close()

    def discard(self) -> None:
        """Close without finishing the tar (the file is to be removed): what a failed write left buffered
        may fail to flush again (a full disk), which is no news."""
        try:
            self.file.close()
        except OSError:
            pass


def temporary_name(out: Path, shard: Shard) -> Path:
    """A new temporary name for ``shard`` in ``out``, unique to this process and call (vtp.core.files)."""
    return files.temporary_path(out / shard.name)


def temporary_names(out: Path, shard: Shard) -> list[Path]:
    """The temporary files of ``shard`` in ``out`` that any writer left (a run stopped while writing it)."""
    return files.temporaries(out / shard.name)


def disk_full(err: BaseException, path: Path, written: int, samples: int, total: int) -> Exception:
    """A full disk while writing shard ``path`` as one line (vtp.core.files.DiskFullError), with the bytes
    the whole shard needs, estimated from the ``written`` bytes of its first ``samples`` of ``total``; any
    other error as it is."""
    full = files.full_error(err)
    if full is None:
        return err
    return files.disk_full(full, path, needed=written * total // samples if samples else None, estimate=True)


class ShardSink:
    """One split's sample stream cut into its planned shards.

    A shard is written under a temporary name and renamed when complete, its record (statistics, count and
    sha256) written first into ``.parts/``.

    Args:
        out: the dataset folder.
        shards: the split's planned shards, in order.
        done: indices of shards already written, whose samples are skipped.
    """

    def __init__(self, out: Path, shards: list[Shard], done: Iterable[int] = ()):
        self.out, self.shards = Path(out), shards
        self.done = set(done)
        self.position = shards[0].start if shards else 0
        self.writer = self.stats = self.current = None

    def _shard_of(self, position: int) -> Shard:
        return next(s for s in self.shards if s.start <= position < s.stop)

    def write(self, sample: dict) -> None:
        """Add the split's next sample to its shard, finishing the shard at its last.

        Args:
            sample: webdataset's sample: ``__key__`` and each file's content.

        Raises:
            SimulationError: a value that cannot be right (NaN, infinity, absurd magnitude).
            OutputError: the disk full, in one line naming the shard and what it needs.
        """
        shard = self._shard_of(self.position)
        self.position += 1
        if shard.index in self.done:
            return
        check_values(sample)
        if self.current is None:
            self.current, self.stats = shard, SampleStats()
            self.tmp = temporary_name(self.out, shard)
            self.writer = TarShardWriter(self.tmp)
        try:
            self.writer.write(sample)
            self.stats.add(sample)
            if self.position == shard.stop:
                self._finish()
        except OSError as err:  # a full disk: one line naming the shard and what it needs
            written, samples = self.writer.offset if self.writer else 0, self.stats.count
            raise disk_full(err, self.out / shard.name, written, samples, shard.stop - shard.start) from None

    def _finish(self) -> None:
        self.writer.close()
        self.writer = None  # closed: an abort after a failure below only drops the temporary file
        finish_shard(self.out, self.tmp, self.current.name, self.stats.to_dict())
        self.done.add(self.current.index)
        self.current = self.writer = None

    def abort(self) -> None:
        """Drop the shard being written (the run stops): the finished ones stay."""
        if self.current is not None:
            if self.writer is not None:
                self.writer.discard()
            self.tmp.unlink(missing_ok=True)
            self.current = self.writer = None


def finish_shard(out: Path, tmp: Path, name: str, stats: dict) -> str:
    """Put the finished shard ``tmp`` in place as ``out/name``: first its record in ``.parts/``, its statistics
    (the count is theirs) and its sha256 (checked on resume and by `vtp data verify`), then the rename. Returns
    the sha256."""
    sha256 = sha256_file(tmp)
    write_atomic(out / PARTS / f"{name}.json", json.dumps(stats | {"sha256": sha256}))
    os.replace(tmp, out / name)
    return sha256


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` under a name of this process's own, then rename: a reader (or another process writing
    the same content) never sees half a file (vtp.core.files.write_text)."""
    files.write_text(path, text)


def write_shard(job: ShardJob, episode: Callable[[int], list[dict]]) -> int:
    """Write the shard of ``job`` from the samples ``episode(e)`` gives for each episode it needs; return its
    sample count. Ctrl-C or a failure leaves no temporary file behind."""
    sink = ShardSink(Path(job.out), [job.shard])
    try:
        for e, first, stop in job.pieces():
            for sample in episode(e)[first:stop]:
                sink.write(sample)
    except BaseException:
        sink.abort()
        raise
    return job.shard.stop - job.shard.start
