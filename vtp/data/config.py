"""What `vtp data` generates: how many episodes, how they split, how they shard, and the scene."""

from __future__ import annotations

from dataclasses import dataclass, field

from vtp.config import from_dict, load_yaml
from vtp.sim.config import SimConfig


@dataclass
class DataConfig:
    episodes: int = 500
    steps: int = 100  # transitions per episode (10 s at 10 Hz)
    seed: int = 0
    split_fractions: dict = field(default_factory=lambda: {"train": 0.8, "val": 0.1, "test": 0.1})
    shard_size: int = 1000  # samples per shard, approximately: shards of a split differ by at most one sample
    min_shards: int = 4  # per split, so that several loader workers (or DDP ranks) each get their own
    workers: int = 2
    sim: SimConfig = field(default_factory=SimConfig)

    def check(self):
        for name in ("episodes", "steps", "shard_size", "min_shards", "workers"):
            if getattr(self, name) < 1:
                yield name, "must be at least 1"
        if set(self.split_fractions) != {"train", "val", "test"}:
            yield "split_fractions", "needs exactly the keys train, val, test"
        elif any(not isinstance(v, (int, float)) or v < 0 for v in self.split_fractions.values()):
            yield "split_fractions", "fractions must be non-negative numbers"
        elif abs(sum(self.split_fractions.values()) - 1) > 1e-6:
            yield "split_fractions", f"must sum to 1, got {sum(self.split_fractions.values())}"
        elif self.episodes < 3:
            yield "episodes", "needs at least 3 episodes: one for each split"


def load_data_config(path: str | None, **overrides) -> DataConfig:
    """Read a yaml config (or the defaults) and apply command-line overrides; every value is checked."""
    data = load_yaml(path) if path else {}
    data.update({k: v for k, v in overrides.items() if v is not None})
    return from_dict(DataConfig, data)
