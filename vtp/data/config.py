"""What `vtp data` generates: how many episodes, how they split, how they shard, and the scene."""

from __future__ import annotations

from dataclasses import dataclass, field

from vtp.core.config import load_config, ranged, to_dict
from vtp.sim.config import SimConfig

# The most a config (or the command line) may ask for: far beyond any config of configs/data, and within what
# one machine holds.
MAX_EPISODES = 1_000_000  # the episodes' order is drawn whole in memory
MAX_STEPS = 10_000  # an episode is held whole in its worker's memory: 10,000 default samples are about 0.4 GB
MAX_SAMPLES = 10_000_000  # episodes x steps, all written to disk: 10 million default samples are about 420 GB
MAX_WORKERS = 1024  # Ray tasks at once; a local run's processes, fewer: by the CPUs (vtp.cli.args.cpu_limit)
MAX_SEED = 2**32 - 1  # 32 bits: numpy and torch take it, and the seeds derived from it (vtp.control.controllers)


@dataclass
class DataConfig:
    """A `vtp data` run: how many episodes of how many steps, how they split and shard, and the scene."""

    episodes: int = ranged(500, min=1, max=MAX_EPISODES)  # episodes simulated, each a fresh scene of its own
    steps: int = ranged(100, min=2, max=MAX_STEPS)  # transitions per episode (10 s at 10 Hz)
    seed: int = ranged(0, min=0, max=MAX_SEED)  # seeds every episode's scene and motion, and the split
    # the shares of the episodes in train, val and test (whole episodes, never samples), summing to 1
    split_fractions: dict = field(default_factory=lambda: {"train": 0.8, "val": 0.1, "test": 0.1})
    shard_size: int = ranged(1000, min=1)  # samples per shard, approximately: shards of a split differ by at most one
    min_shards: int = ranged(4, min=1)  # per split, so that several loader workers (or DDP ranks) each get their own
    workers: int = ranged(2, min=1, max=MAX_WORKERS)  # simulation processes at once; the bytes do not depend on it
    sim: SimConfig = field(default_factory=SimConfig)
    # add the simulator's oracle state at t to every sample (vtp.sim.oracle: box poses and velocities, the joints'
    # friction state, the contacts), as extra files for `vtp budget`; the other files are the same bytes either way
    oracle_state: bool = False

    def check(self):
        if set(self.split_fractions) != {"train", "val", "test"}:
            yield "split_fractions", "needs exactly the keys train, val, test"
        elif any(isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0
                 for v in self.split_fractions.values()):
            yield "split_fractions", "fractions must be non-negative numbers"
        elif abs(sum(self.split_fractions.values()) - 1) > 1e-6:
            yield "split_fractions", f"must sum to 1, got {sum(self.split_fractions.values())}"
        elif self.episodes < 3:
            yield "episodes", "needs at least 3 episodes: one for each split"
        if self.episodes * self.steps > MAX_SAMPLES:
            yield "episodes", (f"{self.episodes} episodes of {self.steps} steps are {self.episodes * self.steps} "
                               f"samples, above the maximum {MAX_SAMPLES} (a run's shards are written to disk)")


def config_record(cfg: DataConfig) -> dict:
    """``cfg`` as a dataset records it (.parts/config.json, dataset.json's ``config``): every field, less
    ``oracle_state`` where it is off, so that a dataset without the oracle files is the same bytes as before the
    option existed."""
    record = to_dict(cfg)
    if not record["oracle_state"]:
        del record["oracle_state"]
    return record


def load_data_config(path: str | None, **overrides) -> DataConfig:
    """Read a yaml config (or the defaults) and apply command-line overrides; every value is checked.

    An error names the key and the file (or the option) it came from.
    """
    return load_config(DataConfig, path, overrides)
