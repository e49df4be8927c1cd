"""`vtp data`: simulate episodes in parallel workers and stream them into webdataset shards.

The bytes on disk depend on the seed alone: episodes are seeded by (seed, episode), simulated in a
fresh world each, and written in episode order whatever the number of workers. Each shard is written
under a temporary name and renamed when complete, with its running statistics and sha256 beside it in
``.parts/``; a run started again with the same config keeps the finished shards that still match their
record (sample count and sha256; a damaged or truncated one is deleted and named) and simulates only
the episodes that the missing shards need. Ctrl-C (KeyboardInterrupt) drops the shard being written.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import webdataset as wds
from tqdm import tqdm

import vtp
from vtp.config import ConfigError, to_dict
from vtp.data.config import DataConfig
from vtp.data.integrity import sha256_file, shard_problem, value_problem
from vtp.data.schema import KEY_FORMAT, SAMPLE_KEYS, SCHEMA_VERSION, SPLITS, split_shard_name
from vtp.data.stats import CONTACT_THRESHOLD_N, SampleStats
from vtp.sim.scene import Camera
from vtp.sim.workers import run_episodes

PARTS = ".parts"


class SimulationError(RuntimeError):
    """The simulator produced a sample that cannot be right (NaN, infinity, absurd magnitude)."""


@dataclass
class Shard:
    split: str
    index: int
    start: int  # first sample of the split in this shard
    stop: int

    @property
    def name(self) -> str:
        return split_shard_name(self.split, self.index)


def split_episodes(cfg: DataConfig) -> dict[str, list[int]]:
    """Assign whole episodes to splits (never samples), reproducibly from the seed."""
    order = np.random.default_rng(np.random.SeedSequence([cfg.seed, 2**31])).permutation(cfg.episodes)
    counts = {s: max(1, int(round(cfg.split_fractions[s] * cfg.episodes))) for s in ("val", "test")}
    counts["train"] = cfg.episodes - counts["val"] - counts["test"]
    if counts["train"] < 1:
        raise ConfigError(f"config key 'episodes': {cfg.episodes} episodes leave none for training")
    out, start = {}, 0
    for split in SPLITS:
        out[split] = sorted(int(e) for e in order[start : start + counts[split]])
        start += counts[split]
    return out


def plan_shards(split: str, n_samples: int, cfg: DataConfig) -> list[Shard]:
    n = min(n_samples, max(cfg.min_shards, -(-n_samples // cfg.shard_size)))
    bounds = [i * n_samples // n for i in range(n + 1)]
    return [Shard(split, i, bounds[i], bounds[i + 1]) for i in range(n)]


# --- writer side -------------------------------------------------------------------------------


class ShardSink:
    """One split's sample stream, cut into its planned shards; finished shards are skipped."""

    def __init__(self, out: Path, shards: list[Shard]):
        self.out, self.shards = out, shards
        self.done = {s.index for s in shards if _finished(out, s)}
        self.position = 0
        self.writer = self.stats = self.current = None

    def needed(self) -> range | None:
        missing = [s for s in self.shards if s.index not in self.done]
        return None if not missing else range(missing[0].start, missing[-1].stop)

    def _shard_of(self, position: int) -> Shard:
        return next(s for s in self.shards if s.start <= position < s.stop)

    def write(self, sample: dict) -> None:
        shard = self._shard_of(self.position)
        self.position += 1
        if shard.index in self.done:
            return
        _check_values(sample)
        if self.current is None:
            self.current, self.stats = shard, SampleStats()
            self.tmp = self.out / f"{shard.name}.tmp"
            self.writer = wds.TarWriter(str(self.tmp), mtime=0)
        self.writer.write(sample)
        self.stats.add(sample)
        if self.position == shard.stop:
            self._finish()

    def _finish(self) -> None:
        self.writer.close()
        part = self.out / PARTS / f"{self.current.name}.json"
        # the shard's sha256 beside its statistics (the count is theirs): checked on resume and by `vtp data verify`
        part.write_text(json.dumps(self.stats.to_dict() | {"sha256": sha256_file(self.tmp)}))
        os.replace(self.tmp, self.out / self.current.name)
        self.done.add(self.current.index)
        self.current = self.writer = None

    def abort(self) -> None:
        """Drop the shard being written (the run stops): the finished ones stay."""
        if self.current is not None:
            self.writer.close()
            self.tmp.unlink(missing_ok=True)
            self.current = self.writer = None


def _check_values(sample: dict) -> None:
    for name, value in sample.items():
        if isinstance(value, np.ndarray) and value.dtype.kind == "f":
            problem = value_problem(value)
            if problem:
                meta = sample.get("meta.json", {})
                raise SimulationError(
                    f"episode {meta.get('episode')} step {meta.get('step')}: {name} {problem}; the simulation is "
                    "unstable with this config (try a larger physics_hz, or less stiffness or damping)"
                )


def _finished(out: Path, shard: Shard) -> bool:
    """Whether ``shard`` was finished by an earlier run and is still whole and as written.

    A damaged or truncated one is deleted with its part file, so that this run writes it again.
    """
    path, part = out / shard.name, out / PARTS / f"{shard.name}.json"
    if not (path.is_file() and part.is_file()):
        return False
    expected = shard.stop - shard.start
    try:
        held = json.loads(part.read_text())
        recorded, sha256 = held["count"], held.get("sha256")  # no sha256: written before vtp recorded it
    except (ValueError, KeyError, TypeError) as err:
        problem = f"its record {part} is unreadable ({err})"
    else:
        problem = (f"its record says {recorded} samples, {expected} expected" if recorded != expected
                   else shard_problem(path, expected, sha256))
    if problem is None:
        if sha256 is None:
            part.write_text(json.dumps(held | {"sha256": sha256_file(path)}))
        return True
    print(f"vtp data: replacing {shard.name}: {problem}", file=sys.stderr)
    path.unlink()
    part.unlink()
    return False


def _check_resume(out: Path, cfg: DataConfig) -> None:
    parts = out / PARTS
    parts.mkdir(parents=True, exist_ok=True)
    marker = parts / "config.json"
    wanted = json.dumps(to_dict(cfg), sort_keys=True)
    if marker.is_file():
        held = json.loads(marker.read_text())
        held.pop("workers", None)
        mine = json.loads(wanted)
        mine.pop("workers", None)
        if held != mine:
            raise ConfigError(
                f"{out} holds shards made with another config; pass a new --out, or delete {out} to start over"
            )
    marker.write_text(wanted)
    for stale in out.glob("*.tar.tmp"):  # a shard that was being written when the last run stopped
        stale.unlink()


def generate(cfg: DataConfig, out: str | Path, progress: bool = True) -> dict:
    """Write (or complete) the dataset in ``out``; return the content of its dataset.json."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _check_resume(out, cfg)
    episodes = split_episodes(cfg)
    sinks = {s: ShardSink(out, plan_shards(s, len(episodes[s]) * cfg.steps, cfg)) for s in SPLITS}

    # episodes in global order; for each, the split it feeds and whether any of its samples are missing
    route = {e: s for s, eps in episodes.items() for e in eps}
    first_sample = {e: i * cfg.steps for s, eps in episodes.items() for i, e in enumerate(eps)}
    todo = []
    for e in sorted(route):
        need = sinks[route[e]].needed()
        if need is not None and first_sample[e] + cfg.steps > need.start and first_sample[e] < need.stop:
            todo.append(e)
    for split, sink in sinks.items():  # skip straight to the first episode this split still needs
        eps = [e for e in todo if route[e] == split]
        sink.position = first_sample[eps[0]] if eps else 0

    bar = tqdm(total=len(todo) * cfg.steps, unit="sample", desc=f"vtp data -> {out}", disable=not progress, smoothing=0.05)
    try:
        for episode_samples in run_episodes(cfg.sim, cfg.seed, todo, cfg.steps, cfg.workers):
            split = route[int(episode_samples[0]["meta.json"]["episode"])]
            for sample in episode_samples:
                sinks[split].write(sample)
            bar.update(len(episode_samples))
    except BaseException:  # Ctrl-C or a failure: keep the finished shards, drop the ones half written
        for sink in sinks.values():
            sink.abort()
        raise
    finally:
        bar.close()
    return write_manifest(out, cfg, episodes, sinks)


def write_manifest(out: Path, cfg: DataConfig, episodes: dict, sinks: dict[str, ShardSink]) -> dict:
    splits, stats = {}, {}
    for split, sink in sinks.items():
        parts = [json.loads((out / PARTS / f"{s.name}.json").read_text()) for s in sink.shards]
        merged = SampleStats.merge(parts)
        stats[split] = merged
        splits[split] = {
            "episodes": episodes[split], "samples": merged.count, "contact_share": merged.contacts / max(merged.count, 1),
            **merged.shares(),
            "shards": [s.name for s in sink.shards], "shard_sizes": [s.stop - s.start for s in sink.shards],
            "shard_sha256": [part["sha256"] for part in parts],
        }
    total = SampleStats.merge([split_stats.to_dict() for split_stats in stats.values()])
    manifest = {
        "schema_version": SCHEMA_VERSION,
        "vtp_version": vtp.__version__,
        "seed": cfg.seed,
        "config": to_dict(cfg),
        "keys": {k: {"dtype": str(d), "shape": list(s)} for k, (d, s) in SAMPLE_KEYS.items()},
        "key_format": KEY_FORMAT,
        "splits": splits,
        "samples": total.count,
        "contact_share": total.contacts / max(total.count, 1),
        # the contact partner: share of the force from the boxes, of samples touching a box, of onsets
        # (no box contact at t, some at t+1); box contact = some link's object force > contact_threshold_N
        **total.shares(),
        "contact_threshold_N": CONTACT_THRESHOLD_N,
        "stats": stats["train"].mean_std(),  # normalisation comes from the training split only
        "camera": Camera(cfg.sim.camera).matrices(),
    }
    tmp = out / "dataset.json.tmp"
    tmp.write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, out / "dataset.json")
    return manifest


def clear(out: str | Path) -> None:
    out = Path(out)
    for path in list(out.glob("*.tar")) + list(out.glob("*.tmp")) + [out / "dataset.json"]:
        path.unlink(missing_ok=True)
    shutil.rmtree(out / PARTS, ignore_errors=True)
