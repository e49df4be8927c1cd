"""`vtp data`: simulate episodes in parallel workers, each writing whole webdataset shards.

The bytes on disk depend on the seed alone: episodes are seeded by (seed, episode), simulated in a fresh
world each, and a shard holds the same samples whichever worker, process or machine writes it. Each shard is
written by one worker under a temporary name and renamed when complete, with its running statistics and
sha256 beside it in ``.parts/`` (vtp/data/shards.py); the parent only hands out shards and, at the end,
merges the records into ``dataset.json``. A run started again with the same config keeps the finished shards
that still match their record (sample count and sha256; a damaged or truncated one is deleted and named) and
simulates only the episodes that the missing shards need. Ctrl-C (KeyboardInterrupt) drops the shards being
written.

Several machines: ``part=(K, N)`` (``vtp data --part K/N``) writes only part K of the N near-equal runs of
consecutive shards into the (shared) folder. The part that finds every shard written writes ``dataset.json``;
``finalize`` (``vtp data --finalize``) does it from any process once they all are.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

from tqdm import tqdm

from vtp.core.config import ConfigError, from_dict
from vtp.core.files import FolderLock
from vtp.core.layout import Layout
from vtp.core.schema import CONTACT_THRESHOLD_N, KEY_FORMAT, SCHEMA_VERSION
from vtp.core.version import __version__
from vtp.data.config import DataConfig, config_record
from vtp.data.dataset_layout import MODALITIES_KEY
from vtp.data.integrity import MANIFEST, shard_problem
from vtp.data.merge import MERGED
from vtp.data.ray_launcher import LAUNCHERS, run_shards_ray
from vtp.data.shards import (  # noqa: F401 (plan_shards, split_episodes: in this module's API)
    PARTS,
    Plan,
    Shard,
    ShardJob,
    ShardSink,
    SimulationError,
    part_of,
    plan_shards,
    split_episodes,
    temporary_names,
    write_atomic,
)
from vtp.data.stats import SampleStats
from vtp.data.workers import run_shards
from vtp.sim.episode import SIMULATOR_REVISION
from vtp.sim.oracle import describe as describe_oracle
from vtp.sim.scene import Camera

CONFIG_MARKER = "config.json"
WRITTEN = "written.json"  # in OUT/.parts of a DatasetWriter's output (vtp data import): not for `vtp data` to resume
SIMULATOR_MARKER = "simulator.json"  # the simulator revision the folder's shards were written with
__all__ = ["PARTS", "IncompleteError", "Shard", "ShardSink", "SimulationError", "clear", "finalize", "generate",
           "plan_shards", "split_episodes"]


class IncompleteError(RuntimeError):
    """`vtp data --finalize` found shards missing or damaged: dataset.json is not written."""


def _finished(out: Path, shard: Shard) -> bool:
    """Whether ``shard`` was finished by an earlier run and is still whole and as written.

    A damaged or truncated one is deleted with its part file, so that this run writes it again.
    """
    problem = _shard_record_problem(out, shard)
    if problem is None:
        return True
    if problem != "missing":
        print(f"vtp data: replacing {shard.name}: {problem}", file=sys.stderr)
        (out / shard.name).unlink(missing_ok=True)
        (out / PARTS / f"{shard.name}.json").unlink(missing_ok=True)
    return False


def _shard_record_problem(out: Path, shard: Shard) -> str | None:
    """What is wrong with a shard on disk against its record in .parts/ ("missing": not written yet)."""
    path, part = out / shard.name, out / PARTS / f"{shard.name}.json"
    if not (path.is_file() and part.is_file()):
        return "missing"
    expected = shard.stop - shard.start
    try:
        held = json.loads(part.read_text())
        recorded, sha256 = held["count"], held["sha256"]
    except KeyError as err:  # a record of a vtp before shards' sha256s were kept: the shard is written anew
        return f"its record {part} holds no {err}: a vtp older than this one wrote it"
    except (ValueError, TypeError) as err:
        return f"its record {part} is unreadable ({err})"
    if recorded != expected:
        return f"its record says {recorded} samples, {expected} expected"
    return shard_problem(path, expected, sha256)


def _comparable(config: dict | DataConfig) -> dict:
    """A config as JSON holds it (tuples as lists), less ``workers``: how many made the shards changes no byte."""
    if isinstance(config, DataConfig):
        config = json.loads(json.dumps(config_record(config)))
    return {k: v for k, v in config.items() if k != "workers"}


def _check_resume(out: Path, cfg: DataConfig, mine: list[Shard]) -> None:
    parts = out / PARTS
    if (parts / MERGED).is_file():
        raise ConfigError(f"{out} was written by `vtp data merge`, not simulated: pass a new --out")
    if (parts / WRITTEN).is_file():
        raise ConfigError(f"{out} was written by vtp.data.DatasetWriter (`vtp data import`), not simulated: "
                          "pass a new --out")
    parts.mkdir(parents=True, exist_ok=True)
    marker = parts / CONFIG_MARKER
    wanted = json.dumps(config_record(cfg))  # in field order: `vtp data --finalize` rebuilds the config from it
    if marker.is_file() and _comparable(json.loads(marker.read_text())) != _comparable(cfg):
        raise ConfigError(
            f"{out} holds shards made with another config; pass a new --out, or delete {out} to start over"
        )
    write_atomic(marker, wanted)
    for shard in mine:  # a shard of this run's that was being written when the last one stopped (the lock says
        for tmp in temporary_names(out, shard):  # no other run writes this run's shards); other parts' may be
            tmp.unlink(missing_ok=True)  # being written right now


def _check_simulator(out: Path, wrote: bool, writes: bool) -> None:
    """Refuse to add shards to a folder whose shards (``wrote``: it holds some) another revision of the
    simulator wrote, as the same config gives other bytes now; a folder with none yet, or a run that ``writes``
    none, is fine."""
    held = _simulator_revision(out) if wrote or (out / PARTS / SIMULATOR_MARKER).is_file() else None
    if writes and held is not None and held != SIMULATOR_REVISION:
        raise ConfigError(
            f"{out} holds shards of simulator revision {held}, and this vtp simulates revision {SIMULATOR_REVISION} "
            f"(vtp.sim.episode.SIMULATOR_REVISION): the same config gives other bytes now; pass a new --out, or delete "
            f"{out} to start over"
        )
    if writes:
        write_atomic(out / PARTS / SIMULATOR_MARKER, json.dumps({"revision": SIMULATOR_REVISION}))


def locks(out: Path, part: tuple[int, int] = (1, 1)) -> list[FolderLock]:
    """The advisory locks a run of ``part`` holds on ``out`` (vtp.core.files.FolderLock): a whole run holds
    the folder alone; the parts of a run share it, each holding its own part. A second run of the same
    folder (or part) is refused: BusyError, "OUT is being written by process PID"."""
    if part == (1, 1):
        return [FolderLock(out)]
    k, n = part
    return [FolderLock(out, exclusive=False), FolderLock(out, name=f".vtp-lock-part-{k}-of-{n}")]


def generate(cfg: DataConfig, out: str | Path, progress: bool = True, part: tuple[int, int] = (1, 1),
             launcher: str = "local", ray_address: str | None = None) -> dict | None:
    """Write (or complete) the dataset in ``out``, or part ``part`` = (K, N) of its shards. Another run writing
    ``out`` (or the same part of it) is refused (``locks``). The bytes written, dataset.json's included, are the
    same whichever launcher runs the workers.

    Args:
        cfg: what to simulate and how to split and shard it (vtp.data.config.DataConfig).
        out: the dataset folder; finished shards of the same config that are still whole are kept.
        progress: a progress bar over the shards.
        part: (K, N): write only the K-th of N near-equal runs of consecutive shards (1-based).
        launcher: "local", ``cfg.workers`` processes of this machine; "ray", Ray tasks, at most ``cfg.workers``
            at a time (vtp.data.ray_launcher).
        ray_address: the Ray cluster to join; None: a local Ray.

    Returns:
        The content of dataset.json, or None when shards of other parts are still missing.

    Raises:
        ConfigError: an unknown launcher, or a folder that holds shards of another config.
        BusyError: another run writes ``out`` (or the same part of it).
        SimulationError: the simulator produced a sample that cannot be right.
    """
    if launcher not in LAUNCHERS:
        raise ConfigError(f"launcher must be one of {list(LAUNCHERS)}, got {launcher!r}")
    if launcher == "ray" and cfg.oracle_state:
        raise ConfigError("oracle_state is written by --launcher local only: drop --launcher ray")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    held = []
    try:
        for lock in locks(out, part):
            held.append(lock.acquire())
        return _generate(cfg, out, progress, part, launcher, ray_address)
    finally:
        for lock in reversed(held):
            lock.release()


def _generate(cfg: DataConfig, out: Path, progress: bool, part: tuple[int, int], launcher: str = "local",
              ray_address: str | None = None) -> dict | None:
    plan = Plan.of(cfg)
    mine = part_of(plan.all(), part)
    _check_resume(out, cfg, mine)
    todo = [s for s in mine if not _finished(out, s)]
    _check_simulator(out, wrote=any(out.glob("*.tar")), writes=bool(todo))
    jobs = [ShardJob(str(out), s, tuple(plan.episodes[s.split]), cfg.steps, cfg.seed) for s in todo]

    where = f"vtp data -> {out}" + ("" if part == (1, 1) else f" (part {part[0]}/{part[1]})")
    bar = tqdm(total=sum(s.stop - s.start for s in todo), unit="sample", desc=where, disable=not progress,
               smoothing=0.05)
    if launcher == "ray":
        results = run_shards_ray(cfg.sim, jobs, cfg.workers, ray_address)
    else:
        results = run_shards(cfg.sim, jobs, cfg.workers, oracle_state=cfg.oracle_state)
    try:
        for _, count in results:
            bar.update(count)
    except BaseException:  # Ctrl-C or a failure: keep the finished shards, drop the ones half written
        results.close()  # the pool's workers are stopped before their temporary files are removed
        for job in jobs:
            for tmp in temporary_names(out, job.shard):
                tmp.unlink(missing_ok=True)
        raise
    finally:
        bar.close()
    for job in jobs:  # what a writer killed mid-shard left, whose shard a retried task then wrote (launcher ray)
        for tmp in temporary_names(out, job.shard):
            tmp.unlink(missing_ok=True)
    if part == (1, 1):  # every shard is this run's own, and checked or just written
        return write_manifest(out, cfg, plan)
    return finalize(out, cfg, checked={s.name for s in mine}, wait=True)


def finalize(out: str | Path, cfg: DataConfig | None = None, checked: set[str] = frozenset(),
             wait: bool = False) -> dict | None:
    """Write ``out``'s dataset.json from its shards' records once every shard is written and whole.

    Args:
        out: a `vtp data` folder, written by one run or by several parts.
        cfg: the config the shards were made with; None: the one recorded in ``.parts/config.json``.
        checked: shard names already checked (count and sha256); the others are checked first.
        wait: with nothing bad but shards missing, return None (other parts are still writing them).

    Returns:
        The content of dataset.json; None when waiting for missing shards.

    Raises:
        FileNotFoundError: ``out`` holds no `vtp data` output.
        ConfigError: ``cfg`` is not the config the shards were made with.
        IncompleteError: a shard missing or damaged, naming them.
    """
    out = Path(out)
    marker = out / PARTS / CONFIG_MARKER
    if not marker.is_file():
        raise FileNotFoundError(f"{marker} not found: {out} holds no `vtp data` output "
                                f"(run `vtp data --out {out}` first)")
    with FolderLock(out, exclusive=False):  # not while a whole run writes the folder (the parts share it)
        return _finalize(out, cfg, marker, checked, wait)


def _finalize(out: Path, cfg: DataConfig | None, marker: Path, checked: set[str], wait: bool) -> dict | None:
    held = json.loads(marker.read_text())
    if cfg is None:
        cfg = from_dict(DataConfig, held)
        if _comparable(cfg) != _comparable(held):
            raise ConfigError(f"{marker} was written by another vtp version; run `vtp data --finalize` with it")
    elif _comparable(cfg) != _comparable(held):
        raise ConfigError(f"{out} holds shards made with another config than the one given")
    plan = Plan.of(cfg)
    problems = {s.name: _shard_record_problem(out, s) if s.name not in checked else None for s in plan.all()}
    missing = [name for name, p in problems.items() if p == "missing"]
    bad = {name: p for name, p in problems.items() if p not in (None, "missing")}
    if bad or (missing and not wait):
        lines = [f"{name}: {p}" for name, p in bad.items()] + ([f"missing: {', '.join(missing)}"] if missing else [])
        raise IncompleteError(f"{out}: {len(bad) + len(missing)} of {len(problems)} shards are not whole ("
                              + "; ".join(lines) + "); rerun the parts that write them")
    if missing:
        return None
    return write_manifest(out, cfg, plan)


def write_manifest(out: Path, cfg: DataConfig, plan: Plan) -> dict:
    """dataset.json of a simulated dataset, from its shards' records in ``.parts/``."""
    manifest = build_manifest(out, plan, cfg.sim.layout(), {
        "simulator_revision": _simulator_revision(out), "seed": cfg.seed, "config": config_record(cfg),
    }, camera=Camera(cfg.sim.camera).matrices(),
        **({"oracle_state": describe_oracle(cfg.sim)} if cfg.oracle_state else {}))
    write_atomic(out / MANIFEST, json.dumps(manifest, indent=1))
    return manifest


def build_manifest(out: Path, plan: Plan, layout: Layout, source: dict, **more) -> dict:
    """The content of dataset.json for the shards of ``plan`` in ``out``, whose records (statistics, counts,
    sha256) are in ``.parts/``: ``source`` (what wrote the samples: the simulator's revision, seed and config,
    or an import's) and the ``layout`` first, the splits and statistics after, ``more`` last."""
    splits, stats = {}, {}
    for split, shards in plan.shards.items():
        parts = [json.loads((out / PARTS / f"{s.name}.json").read_text()) for s in shards]
        merged = SampleStats.merge(parts)
        stats[split] = merged
        splits[split] = {
            "episodes": plan.episodes[split], **merged.summary(),
            "shards": [s.name for s in shards], "shard_sizes": [s.stop - s.start for s in shards],
            "shard_sha256": [part["sha256"] for part in parts],
        }
    total = SampleStats.merge([split_stats.to_dict() for split_stats in stats.values()])
    return {
        "schema_version": SCHEMA_VERSION,
        "vtp_version": __version__,
        **source,
        MODALITIES_KEY: layout.to_json(),
        "keys": {k: {"dtype": str(d), "shape": list(s)} for k, (d, s) in layout.sample_keys().items()},
        "key_format": KEY_FORMAT,
        "splits": splits,
        # the samples, the share in contact and the contact partner's: share of the force from the boxes, of samples
        # touching a box, of onsets (no box contact at t, some at t+1); box contact = some link's object force >
        # contact_threshold_N
        **total.summary(),
        "contact_threshold_N": CONTACT_THRESHOLD_N,
        "stats": stats["train"].mean_std(),  # normalisation comes from the training split only
        **more,
    }


def _simulator_revision(out: Path) -> int:
    """The simulator revision that wrote the folder's shards, as its marker records it.

    Raises:
        ConfigError: a folder of shards without the marker, which a vtp before the simulator's revisions wrote.
    """
    marker = out / PARTS / SIMULATOR_MARKER
    if not marker.is_file():
        raise ConfigError(f"{out} holds shards without {marker.name}, the simulator revision they were made with: a "
                          f"vtp older than this one wrote them; pass a new --out, or delete {out} to start over")
    return json.loads(marker.read_text())["revision"]


def clear(out: str | Path) -> None:
    """Delete a `vtp data` folder's shards, records and dataset.json; a missing folder is left alone.

    Args:
        out: the `vtp data` folder.

    Raises:
        BusyError: another run writes the folder.
    """
    out = Path(out)
    if not out.is_dir():
        return
    with FolderLock(out):
        for path in list(out.glob("*.tar")) + list(out.glob("*.tmp")) + [out / MANIFEST]:
            path.unlink(missing_ok=True)
        shutil.rmtree(out / PARTS, ignore_errors=True)
