"""A dataset's plan from its config: the episodes of each split, and the shards they fill."""

from __future__ import annotations

from dataclasses import dataclass

from vtp.core.schema import SPLITS
from vtp.data import shards as _shards
from vtp.data.config import DataConfig
from vtp.data.shards import Shard


def split_episodes(cfg: DataConfig) -> dict[str, list[int]]:
    """Assign whole episodes to splits (never samples), reproducibly from the seed.

    Args:
        cfg: the data config: its seed, episodes and split_fractions.

    Returns:
        Split (train, val, test) -> its episode indices, ascending.

    Raises:
        ConfigError: too few episodes to leave one for training.
    """
    return _shards.split_episodes(cfg.seed, cfg.episodes, cfg.split_fractions)


def plan_shards(split: str, n_samples: int, cfg: DataConfig) -> list[Shard]:
    """Cut a split's samples into shards of about ``cfg.shard_size``, at least ``cfg.min_shards`` of them (fewer
    where the split has fewer samples), near equal in size.

    Args:
        split: train, val or test.
        n_samples: the split's samples.
        cfg: the data config: its shard_size and min_shards.

    Returns:
        The split's shards, in order.
    """
    return _shards.plan_split(split, n_samples, cfg.shard_size, cfg.min_shards)


@dataclass
class Plan:
    """Every shard of a config, split by split, and the episodes behind them."""

    episodes: dict[str, list[int]]
    shards: dict[str, list[Shard]]

    @classmethod
    def of(cls, cfg: DataConfig) -> Plan:
        episodes = split_episodes(cfg)
        return cls(episodes, {s: plan_shards(s, len(episodes[s]) * cfg.steps, cfg) for s in SPLITS})

    def all(self) -> list[Shard]:
        return [shard for split in SPLITS for shard in self.shards[split]]
