"""Episodes simulated in parallel processes, returned in episode order whatever their number.

Kept free of torch and webdataset: each spawned worker imports only this module and the simulator.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Iterator

from vtp.sim.config import SimConfig
from vtp.sim.episode import Simulation

_sim: Simulation | None = None


def _init_worker(cfg: SimConfig) -> None:
    global _sim
    _sim = Simulation(cfg)


def _simulate(job: tuple[int, int, int]) -> list[dict]:
    seed, episode, steps = job
    return list(_sim.episode(seed, episode, steps))


def run_episodes(cfg: SimConfig, seed: int, episodes: list[int], steps: int, workers: int) -> Iterator[list[dict]]:
    """Yield the transitions of each episode, in the order given."""
    jobs = [(seed, e, steps) for e in episodes]
    if workers <= 1 or len(jobs) <= 1:
        _init_worker(cfg)
        yield from map(_simulate, jobs)
        return
    ctx = mp.get_context("spawn")  # a fresh interpreter per worker: no PyBullet state is inherited
    with ctx.Pool(min(workers, len(jobs)), initializer=_init_worker, initargs=(cfg,)) as pool:
        yield from pool.imap(_simulate, jobs)
