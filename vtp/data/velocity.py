"""The ``velocity`` input: proprioception's change over the last logging step, proprio_t - proprio_t-1 (and any
modality whose spec derives it so: vtp.core.modalities.PREVIOUS_STEP_KEYS).

A sample holds the state at t only, and the finger is not quasi-static at 10 Hz: its joints move about as
much in one step as they vary overall, so the next state depends on a velocity that no single reading
shows. A robot reads it from its encoders' last two values; here it is derived from the previous sample of
the same episode (the shards hold each episode's samples in step order). It is zero at an episode's first
step, which has no previous reading. Units are those of proprioception per 0.1 s step (rad, m); the
batches scale it by proprioception's std, centred at zero (vtp.data.normalization).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np

from vtp.core.modalities import BATCH_KEYS, PREVIOUS_STEP_KEYS
from vtp.core.schema import parse_sample_key


def previous_field(file: str) -> str:
    """The raw-sample field holding the previous step's bytes of ``file`` (None at an episode's first step)."""
    return f"__previous_{file}__"


def sources(keys) -> list[str]:
    """The files that batch keys derived from the previous step (of ``keys``) are derived from."""
    return list(dict.fromkeys(BATCH_KEYS[k].file for k in keys if k in PREVIOUS_STEP_KEYS))


def velocity(proprio: np.ndarray, episode: np.ndarray, step: np.ndarray) -> np.ndarray:
    """[N, 23] velocities of samples given in any order, from the split's own samples.

    Raises ValueError where a sample past its episode's first step has no previous step in the split.
    """
    proprio, episode, step = np.asarray(proprio), np.asarray(episode, np.int64), np.asarray(step, np.int64)
    position = {(e, s): i for i, (e, s) in enumerate(zip(episode.tolist(), step.tolist()))}
    out = np.zeros_like(proprio)
    for i, (e, s) in enumerate(zip(episode.tolist(), step.tolist())):
        if s == 0:
            continue
        j = position.get((e, s - 1))
        if j is None:
            raise ValueError(f"episode {e} step {s} has no step {s - 1} in its split, so no velocity")
        out[i] = proprio[i] - proprio[j]
    return out


def with_previous(shards: list[str], split_shards: list[str], read: Callable[[str], Iterator[dict]],
                  files: list[str]) -> Iterator[dict]:
    """The raw samples of ``shards`` (some of ``split_shards``, the split's shards in stored order; any
    order), each with the previous step's bytes of each of ``files`` under ``previous_field(file)``: from the
    sample before it in its shard or, for a shard whose first sample continues an episode, from the last sample
    of the shard before it in the split (read once more unless just read). ``read(shard)`` yields a shard's raw
    samples."""
    before = dict(zip(split_shards[1:], split_shards[:-1]))
    last_of: dict[str, tuple[tuple[int, int], dict[str, bytes]]] = {}
    for shard in shards:
        previous: tuple[tuple[int, int], bytes] | None = None
        for raw in read(shard):
            episode, step = parse_sample_key(raw["__key__"])
            if previous is None and step > 0:
                previous = last_of.get(before.get(shard, "")) or _last_sample(before.get(shard), read, files)
            if step == 0:
                raw |= {previous_field(f): None for f in files}
            elif previous is not None and previous[0] == (episode, step - 1):
                raw |= {previous_field(f): previous[1][f] for f in files}
            else:
                raise ValueError(f"sample {raw['__key__']} of {shard}: the previous step of its episode is not the "
                                 "sample before it, so it has no velocity (shards out of step order?)")
            previous = ((episode, step), {f: bytes(raw[f]) for f in files})
            yield raw
        if previous is not None:
            last_of[shard] = previous


def _last_sample(shard: str | None, read: Callable[[str], Iterator[dict]],
                 files: list[str]) -> tuple[tuple[int, int], dict[str, bytes]] | None:
    if shard is None:
        return None
    last = None
    for raw in read(shard):
        last = raw
    return None if last is None else (parse_sample_key(last["__key__"]), {f: bytes(last[f]) for f in files})
