"""`vtp control --record DIR`: the transitions the controllers executed, as `vtp data` samples.

A model-based controller is only as good as its model where the controller takes the robot. Data from the
random waypoint policy seldom holds the tip against a box's edge, or pushes a box hard, and that is where the
touch task lives. PlaNet (Hafner et al. 2019) closes this gap by adding the planner's own episodes to the
training data and training again; `vtp data merge` adds a recording to a dataset's training split.

Each executed step becomes one sample of the schema (vtp.core.schema), built by the simulator as `vtp data`
builds it (``Simulation.observe`` and ``Simulation.transition``: the camera image, the exact flow, the boxes'
force and distance), its action the one executed. The privileged planner's rollouts are not recorded: only
what the robot did. Episodes are numbered in the order they were played; each sample's meta.json names the
task, controller and the scene's episode under ``recorded``.

DIR receives ``train-NNNNNN.tar`` shards of up to ``shard_size`` samples (each written under a temporary
name, its statistics and sha256 in ``.parts/``, then renamed, as `vtp data` writes them) and, at the end,
``recording.json``: the scene, the seed, the episodes and the shards.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from vtp.control.scene import Reading, Scene
from vtp.core.config import ConfigError, to_json_dict
from vtp.core.files import temporary_path
from vtp.core.schema import KEY_FORMAT, SCHEMA_VERSION, split_shard_name
from vtp.core.version import __version__
from vtp.data.integrity import MANIFEST, RECORDING
from vtp.data.shards import PARTS, TarShardWriter, check_values, finish_shard, write_atomic
from vtp.data.stats import SampleStats
from vtp.sim.episode import SIMULATOR_REVISION


class ShardStreamWriter:
    """Training shards of an open-ended stream of samples: a new shard every ``shard_size`` samples."""

    def __init__(self, out: Path, shard_size: int = 1000):
        self.out, self.shard_size = out, shard_size
        (out / PARTS).mkdir(parents=True, exist_ok=True)
        self.shards: list[dict] = []
        self.writer = None

    def write(self, sample: dict) -> None:
        check_values(sample)
        if self.writer is None:
            self.name = split_shard_name("train", len(self.shards))
            self.tmp = temporary_path(self.out / self.name)
            self.writer, self.stats = TarShardWriter(self.tmp), SampleStats()
        self.writer.write(sample)
        self.stats.add(sample)
        if self.stats.count == self.shard_size:
            self._finish()

    def _finish(self) -> None:
        self.writer.close()
        self.writer = None
        sha256 = finish_shard(self.out, self.tmp, self.name, self.stats.to_dict())
        self.shards.append({"name": self.name, "samples": self.stats.count, "sha256": sha256})

    def close(self) -> list[dict]:
        """Finish the shard being written; the shards written, in order."""
        if self.writer is not None:
            self._finish()
        return self.shards

    def abort(self) -> None:
        """Drop the shard being written (the run stops): the finished ones stay."""
        if self.writer is not None:
            self.writer.discard()
            self.tmp.unlink(missing_ok=True)
            self.writer = None


def _held(out: Path) -> str | None:
    """What ``out`` holds that a recording may not be written over, as "OUT <this>"; None: nothing."""
    if out.exists() and not out.is_dir():
        return "is a file, not a folder"
    if (out / RECORDING).exists():
        return f"already holds a recording ({RECORDING})"
    if (out / MANIFEST).exists():
        return f"holds a dataset ({MANIFEST} of `vtp data`, `vtp data import` or `vtp data merge`)"
    if any(out.glob("*.tar")):
        return "holds shards (*.tar) of an unfinished recording or dataset"
    return None


class Recorder:
    """Record the episodes played in ``scene`` into ``out`` (see the module's docstring)."""

    def __init__(self, out: str | Path, shard_size: int = 1000, **about):
        self.out = Path(out)
        if (held := _held(self.out)) is not None:
            raise ConfigError(f"{self.out} {held}: pass a new --record folder")
        self.out.mkdir(parents=True, exist_ok=True)
        self.about, self.sim, self.seed = about, None, None
        self.sink = ShardStreamWriter(self.out, shard_size)
        self.episodes: list[dict] = []
        self.obs = None

    def begin(self, scene: Scene, seed: int, task: str, controller: str, episode: int, reading: Reading) -> None:
        """A new episode of ``scene`` (the data scene's episode ``episode`` of ``seed``), the arm where
        ``reading`` was taken. Every episode of a recording comes from the same scene and seed."""
        sim = to_json_dict(scene.cfg)
        if self.sim is not None and (sim, seed) != (self.sim, self.seed):
            raise ConfigError(f"{self.out}: a recording holds the episodes of one scene and seed; this episode's "
                              f"differ from the first's (seed {seed} against {self.seed})")
        self.scene, self.sim, self.seed = scene, sim, seed
        self.index, self.t = len(self.episodes), 0
        self.meta = self.scene.sim.scene_meta()
        self.episodes.append({"episode": self.index, "task": task, "controller": controller, "scene_episode": episode,
                              "steps": 0})
        self.obs = self._observe(reading)

    def _observe(self, reading: Reading):
        return self.scene.sim.observe((reading.force, reading.object_force))

    def step(self, executed: np.ndarray, reading: Reading) -> None:
        """The transition by the ``executed`` action to ``reading``."""
        nxt = self._observe(reading)
        record = self.episodes[-1]
        recorded = {k: record[k] for k in ("task", "controller", "scene_episode")}
        self.sink.write(self.scene.sim.transition(self.obs, executed, nxt, self.index, self.t, self.seed, self.meta,
                                                  recorded=recorded))
        self.obs, self.t = nxt, self.t + 1
        record["steps"] = self.t

    def close(self) -> dict:
        """Finish the last shard and write recording.json; its content."""
        shards = self.sink.close()
        recording = {
            "schema_version": SCHEMA_VERSION, "vtp_version": __version__, "simulator_revision": SIMULATOR_REVISION,
            "key_format": KEY_FORMAT, "seed": self.seed, "sim": self.sim,
            **self.about, "samples": sum(s["samples"] for s in shards), "episodes": self.episodes, "shards": shards,
        }
        write_atomic(self.out / RECORDING, json.dumps(recording, indent=1))
        return recording

    def abort(self) -> None:
        self.sink.abort()
