"""``DatasetWriter``: any robot's episodes into a vtp dataset, the same shards and dataset.json `vtp data` writes.

An episode is given as arrays, one row per step, in SI units (vtp.core.layout.to_si converts others):

- the observations ``proprio`` [T+1, P] and, as the layout has them, ``force`` [T+1, F] (N), ``rgb``
  [T+1, H, W, 3] uint8, ``object_force`` [T+1, F]: the state at steps 0..T. Or, for any of them, the explicit
  pair ``proprio`` [T, P] and ``next_proprio`` [T, P] (robomimic's ``obs`` and ``next_obs``): the state before
  and after each transition, for data whose next state is not the following step's state;
- ``action`` [T, A]: the action of each transition, from step t to t+1;
- ``flow`` [T, H, W, 2] (pixels, from t to t+1), where the flow is given (``flow="given"``);
- ``object_distance`` [T, F] (or [T+1, F], the last row unused): a state at t only.

Each array is checked against the layout (shape, dtype, every value finite and within ±1e6) and refused with
an [`EpisodeError`][vtp.data.episode_arrays.EpisodeError], one line naming the episode, the array and the step.
Images of another size are centre-cropped to a square and resized to the layout's ``image_size`` (a given flow
with them, its vectors scaled); ``flow="farneback"`` computes the flow from the stored images (OpenCV's Farneback).

Episodes are buffered, one file each, in a temporary folder beside ``out`` (memory stays one episode's).
``close()`` splits them by episode (an episode's ``split=`` wins; the others by ``split_episodes(seed, n,
split_fractions)``, as `vtp data` does), writes each split's episodes in ascending index, their samples in
step order, into shards planned as `vtp data` plans them (``shard_size``, ``min_shards``), with the same
ShardSink, writes dataset.json and renames the folder to ``out``. A failure, an exception in the ``with``
block, or ``abort()`` leaves no ``out`` (an ``out`` replaced with ``overwrite`` stays as it was).
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from vtp.core.config import ConfigError
from vtp.core.files import OutputError, disk_full, full_error, unique_suffix
from vtp.core.layout import Layout, LayoutError
from vtp.core.schema import SPLITS, sample_key
from vtp.data.episode_arrays import FLOW_MODES, EpisodeError, episode_files, sample_at
from vtp.data.integrity import MANIFEST
from vtp.data.shards import PARTS, Plan, ShardSink, plan_shards, split_episodes, write_atomic
from vtp.data.writer import WRITTEN, build_manifest

__all__ = ["DatasetWriter", "EpisodeError", "refuse_out"]
BUFFER = ".episodes"  # in the temporary folder: one .npz per episode added, removed before the rename
SPLIT_NAMES = {"train": "train", "val": "val", "valid": "val", "validation": "val", "test": "test"}


class DatasetWriter:
    """Write episodes of a robot of ``layout`` into the vtp dataset ``out`` (see the module's docstring).

    Args:
        out: the dataset folder to write; refused if it exists, unless ``overwrite`` (and it is empty or a vtp
            dataset).
        layout: what each sample holds (vtp.core.layout.Layout): channels, units, image size, flow.
        split_fractions: the shares of train, val and test for episodes given without a split.
        seed: the seed of that split.
        shard_size: samples per shard, about (as `vtp data`'s config key).
        min_shards: shards per split at least (as `vtp data`'s; fewer where a split has fewer samples).
        flow: where the flow comes from when the layout holds it: "given" (each episode's ``flow``) or
            "farneback" (computed from the images); "none" for a layout without. None: "given" if the
            layout holds flow, else "none".
        source: what dataset.json records as the data's origin (e.g. ``{"import": {...}, "control_hz": 10}``).
        overwrite: replace an existing ``out``.
        progress: a progress bar while the shards are written.

    Raises:
        ConfigError: split fractions that are not train, val and test summing to 1, or a shard size or count
            below 1.
        LayoutError: a flow mode unknown, or one that does not go with the layout.
        OutputError: an ``out`` that may not be written (see [`refuse_out`][vtp.data.dataset_writer.refuse_out]).
    """

    def __init__(self, out: str | Path, layout: Layout, split_fractions: Mapping[str, float] | None = None,
                 seed: int = 0, shard_size: int = 1000, min_shards: int = 4, flow: str | None = None,
                 source: Mapping | None = None, overwrite: bool = False, progress: bool = False):
        self.out, self.layout = Path(out), layout
        self.fractions = dict(split_fractions or {"train": 0.8, "val": 0.1, "test": 0.1})
        if set(self.fractions) != set(SPLITS) or abs(sum(self.fractions.values()) - 1) > 1e-6 or any(
                not isinstance(v, (int, float)) or v < 0 for v in self.fractions.values()):
            raise ConfigError(f"split_fractions {self.fractions}: needs train, val and test, non-negative, summing "
                              "to 1")
        for name, value in (("shard_size", shard_size), ("min_shards", min_shards)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"{name} must be an integer >= 1, got {value!r}")
        self.flow = flow or ("given" if layout.flow else "none")
        if self.flow not in FLOW_MODES:
            raise LayoutError(f"flow {self.flow!r}: one of {', '.join(FLOW_MODES)}")
        if (self.flow != "none") != layout.flow:
            raise LayoutError(f"flow {self.flow!r}, but the layout {'holds' if layout.flow else 'holds no'} flow: "
                              "'none' goes with a layout without flow, 'given' or 'farneback' with one")
        self.seed, self.shard_size, self.min_shards = seed, shard_size, min_shards
        self.source, self.overwrite, self.progress = dict(source or {}), overwrite, progress
        self.episodes: dict[int, tuple[int, str | None]] = {}  # index -> (transitions, its split or None)
        self.manifest: dict | None = None
        self._refuse_out()
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.out.with_name(f".{self.out.name}.{unique_suffix()}.tmp")
        (self.tmp / BUFFER).mkdir(parents=True)
        (self.tmp / PARTS).mkdir()

    def _refuse_out(self) -> None:
        refuse_out(self.out, self.overwrite)

    # --- episodes ----------------------------------------------------------------------------------------

    def add_episode(self, arrays: Mapping[str, np.ndarray], episode: int | None = None, split: str | None = None,
                    meta: Mapping | Sequence[Mapping] | None = None) -> int:
        """Check, convert and buffer one episode.

        Args:
            arrays: the episode's arrays by name, one row per step, in SI units (see the module's docstring).
            episode: its index; None: one past the largest so far.
            split: "train", "val" (or "valid") or "test"; None: drawn at ``close()``.
            meta: what each sample's meta.json holds after its episode and step: one dict for every step, or a
                list of one per transition.

        Returns:
            The episode's index.

        Raises:
            EpisodeError: an array that does not fit the layout, an index given twice or negative, or a split
                unknown, in one line naming the episode, the array and the step.
            RuntimeError: the writer was closed or aborted.
        """
        if self.manifest is not None or not self.tmp.is_dir():
            raise RuntimeError("DatasetWriter: add_episode after close() or abort()")
        if episode is None:
            episode = max(self.episodes, default=-1) + 1
        if isinstance(episode, bool) or not isinstance(episode, (int, np.integer)) or episode < 0:
            raise EpisodeError(f"episode index {episode!r}: a non-negative integer")
        episode = int(episode)
        if episode in self.episodes:
            raise EpisodeError(f"episode {episode} was added already: each index once")
        if split is not None and split not in SPLIT_NAMES:
            raise EpisodeError(f"episode {episode}: split {split!r}, one of train, val, test")
        files = episode_files(arrays, self.layout, self.flow, episode)
        steps = len(files["action.npy"])
        files["meta.json"] = _meta_lines(meta, steps, episode)
        path = self.tmp / BUFFER / f"{episode:06d}.npz"
        try:
            with open(path, "wb") as f:
                np.savez(f, **{k.replace(".", "_"): v for k, v in files.items()})
        except OSError as err:
            raise self._one_line(err) from None
        self.episodes[episode] = (steps, SPLIT_NAMES.get(split) if split else None)
        return episode

    def _one_line(self, err: OSError) -> Exception:
        full = full_error(err)
        return disk_full(full, self.out) if full else err

    # --- the dataset -------------------------------------------------------------------------------------

    def splits(self) -> dict[str, list[int]]:
        """The episodes of each split, ascending: the given splits, the others drawn from the seed.

        Returns:
            Split (train, val, test) -> its episode indices.

        Raises:
            ConfigError: a split that would hold no episode.
        """
        given = {s: sorted(e for e, (_, split) in self.episodes.items() if split == s) for s in SPLITS}
        rest = sorted(e for e, (_, split) in self.episodes.items() if split is None)
        if rest:
            try:
                drawn = split_episodes(self.seed, len(rest), self.fractions)
            except ConfigError:
                raise ConfigError(f"{len(rest)} episodes without a split leave none for training: give each a "
                                  "split, or more episodes") from None
            for s in SPLITS:
                given[s] = sorted(given[s] + [rest[i] for i in drawn[s]])
        if empty := [s for s in SPLITS if not given[s]]:
            raise ConfigError(f"the {' and '.join(empty)} split{'s' if len(empty) > 1 else ''} would hold no episode "
                              f"({len(self.episodes)} episodes): vtp trains, validates and tests on whole episodes")
        return given

    def close(self) -> dict:
        """Write the shards and dataset.json and put the folder in place as ``out``; a failure leaves no ``out``.

        Returns:
            dataset.json's content (the same again on a second call).

        Raises:
            ConfigError: no episode added, or a split left without one.
            OutputError: the disk full, in one line naming ``out``.
        """
        if self.manifest is not None:
            return self.manifest
        try:
            if not self.episodes:
                raise ConfigError("no episode was added: nothing to write")
            episodes = self.splits()
            plan = Plan(episodes, {s: plan_shards(s, sum(self.episodes[e][0] for e in episodes[s]), self.shard_size,
                                                  self.min_shards) for s in SPLITS})
            self._write_shards(plan)
            source = {**self.source, "episode_split": {"seed": self.seed, "fractions": self.fractions,
                                                       "given": sum(s is not None for _, s in self.episodes.values())}}
            if self.layout.flow:
                source["flow_source"] = self.flow
            manifest = build_manifest(self.tmp, plan, self.layout, source)
            shutil.rmtree(self.tmp / BUFFER)
            write_atomic(self.tmp / PARTS / WRITTEN, json.dumps(source))
            write_atomic(self.tmp / MANIFEST, json.dumps(manifest, indent=1))
            self._put_in_place()
        except BaseException as err:
            self.abort()
            if (full := full_error(err)) is not None and not isinstance(err, OutputError):
                raise disk_full(full, self.out) from None
            raise
        self.manifest = manifest
        return manifest

    def _write_shards(self, plan: Plan) -> None:
        from tqdm import tqdm

        bar = tqdm(total=sum(n for n, _ in self.episodes.values()), unit="sample", desc=f"writing {self.out}",
                   disable=not self.progress)
        try:
            for split in SPLITS:
                sink = ShardSink(self.tmp, plan.shards[split])
                try:
                    for episode in plan.episodes[split]:
                        with np.load(self.tmp / BUFFER / f"{episode:06d}.npz") as held:
                            files = {k.replace("_npy", ".npy").replace("_json", ".json"): held[k] for k in held.files}
                        for t in range(self.episodes[episode][0]):
                            sink.write({"__key__": sample_key(episode, t), **sample_at(files, t)})
                        bar.update(self.episodes[episode][0])
                except BaseException:
                    sink.abort()
                    raise
        finally:
            bar.close()

    def _put_in_place(self) -> None:
        old = None
        if self.out.exists():  # empty, or a vtp dataset to replace (checked when the writer was made)
            self._refuse_out()
            old = self.out.with_name(f".{self.out.name}.{unique_suffix()}.old")
            os.rename(self.out, old)
        os.rename(self.tmp, self.out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)

    def abort(self) -> None:
        """Drop everything written so far: no ``out`` is left (an existing one stays)."""
        shutil.rmtree(self.tmp, ignore_errors=True)

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, kind, value, traceback) -> None:
        if kind is None:
            self.close()
        else:
            self.abort()


def refuse_out(out: Path, overwrite: bool) -> None:
    """Refuse an output folder that may not be written: it may be absent, an empty folder, or (with
    ``overwrite``) a vtp dataset.

    Args:
        out: the dataset folder to write.
        overwrite: whether an existing vtp dataset there may be replaced.

    Raises:
        OutputError: ``out`` is a file, holds files and ``overwrite`` is off, or holds files but no dataset.json.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out} is a file, not a folder: name a new folder for the dataset")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise OutputError(f"{out} exists: pass --overwrite to replace it, or name another --out")
        if not (out / MANIFEST).is_file():
            raise OutputError(f"{out} holds files but no {MANIFEST}: it is not a vtp dataset, so it is not "
                              "replaced; name another --out")


def _meta_lines(meta, steps: int, episode: int) -> np.ndarray:
    """Each transition's meta.json as a JSON line, its episode and step first."""
    per_step = [meta] * steps if meta is None or isinstance(meta, Mapping) else list(meta)
    if len(per_step) != steps:
        raise EpisodeError(f"episode {episode}: meta has {len(per_step)} entries for {steps} transitions")
    lines = []
    for t, entry in enumerate(per_step):
        if entry is not None and not isinstance(entry, Mapping):
            raise EpisodeError(f"episode {episode}, step {t}: meta is a {type(entry).__name__}, not a mapping")
        rest = {k: v for k, v in (entry or {}).items() if k not in ("episode", "step")}
        try:
            lines.append(json.dumps({"episode": episode, "step": t, **rest}))
        except (TypeError, ValueError) as err:
            raise EpisodeError(f"episode {episode}, step {t}: meta is not JSON ({err})") from None
    return np.array(lines, dtype=str)
