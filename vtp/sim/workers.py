"""Episodes simulated in parallel processes, returned in episode order whatever their number.

Kept free of torch and webdataset: each spawned worker imports only this module and the simulator.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
import threading
from collections.abc import Iterator

from vtp.sim.config import SimConfig
from vtp.sim.episode import Simulation

_sim: Simulation | None = None


def _init_worker(cfg: SimConfig) -> None:
    global _sim
    _sim = Simulation(cfg)


def _init_pool_worker(cfg: SimConfig) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle: it terminates the pool
    _init_worker(cfg)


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
    # the workers start with SIGINT ignored (inherited through exec), so that a Ctrl-C, which the terminal
    # sends to every process of the group, reaches the parent alone, even while a worker still imports;
    # the parent's KeyboardInterrupt then leaves the `with`, which terminates the pool
    main_thread = threading.current_thread() is threading.main_thread()  # where signal handlers may be set
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main_thread else None
    try:
        pool = ctx.Pool(min(workers, len(jobs)), initializer=_init_pool_worker, initargs=(cfg,))
    finally:
        if previous is not None:  # None: no handler to give back (not the main thread, or one set from C)
            signal.signal(signal.SIGINT, previous)
    with pool:
        yield from pool.imap(_simulate, jobs)
