"""Whole shards simulated and written in parallel processes.

Each worker simulates the episodes a shard needs and writes the shard itself (vtp/data/shards.py): nothing but
a shard's name and sample count passes back through the parent, which would otherwise serialise the workers.

Kept free of torch and webdataset: each spawned worker imports only this module, the simulator and
vtp/data/shards.py.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
import threading
from collections.abc import Iterator

from vtp.data.shards import ShardJob, write_shard
from vtp.sim.config import SimConfig
from vtp.sim.episode import Simulation

_sim: Simulation | None = None
_sim_cfg: tuple[SimConfig, bool] | None = None  # the config and oracle_state _sim was made with
_last: tuple[tuple[int, int, int], list[dict]] | None = None  # the last episode simulated, for the next shard


def _init_worker(cfg: SimConfig, oracle_state: bool = False) -> None:
    global _sim, _sim_cfg, _last
    if _sim is not None:  # in-process runs, one after another: one PyBullet client at a time
        _sim.close()
    _sim, _sim_cfg, _last = Simulation(cfg, oracle_state=oracle_state), (cfg, oracle_state), None


def write_with(cfg: SimConfig, job: ShardJob) -> tuple[str, int]:
    """Write the shard of ``job`` in this process, with its simulation of ``cfg`` (made on the first call, kept
    for the next ones): the body of a task of another launcher (vtp.data.ray_launcher), whose worker processes
    live on between tasks as the pool's do."""
    if _sim is None or _sim_cfg != (cfg, False):
        _init_worker(cfg)
    return _write(job)


def _init_pool_worker(cfg: SimConfig, oracle_state: bool) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle: it terminates the pool
    _init_worker(cfg, oracle_state)


def _episode_samples(seed: int, episode: int, steps: int) -> list[dict]:
    """The samples of one episode; an episode that two shards share is simulated once per worker that needs it."""
    global _last
    key = (seed, episode, steps)
    if _last is None or _last[0] != key:
        _last = (key, list(_sim.episode(seed, episode, steps)))
    return _last[1]


def _write(job: ShardJob) -> tuple[str, int]:
    return job.shard.name, write_shard(job, lambda e: _episode_samples(job.seed, e, job.steps))


def _pool(cfg: SimConfig, workers: int, oracle_state: bool):
    ctx = mp.get_context("spawn")  # a fresh interpreter per worker: no PyBullet state is inherited
    # the workers start with SIGINT ignored (inherited through exec), so that a Ctrl-C, which the terminal
    # sends to every process of the group, reaches the parent alone, even while a worker still imports;
    # the parent's KeyboardInterrupt then leaves the `with`, which terminates the pool
    main_thread = threading.current_thread() is threading.main_thread()  # where signal handlers may be set
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main_thread else None
    try:
        return ctx.Pool(workers, initializer=_init_pool_worker, initargs=(cfg, oracle_state))
    finally:
        if previous is not None:  # None: no handler to give back (not the main thread, or one set from C)
            signal.signal(signal.SIGINT, previous)


def run_shards(cfg: SimConfig, jobs: list[ShardJob], workers: int,
               oracle_state: bool = False) -> Iterator[tuple[str, int]]:
    """Write the shard of each job; yield (shard name, samples) as each is finished, in no fixed order.

    Jobs are handed out in the order given, one at a time: a worker that is done takes the next.
    ``oracle_state``: the samples get the simulator's oracle files too (vtp.sim.oracle)."""
    if workers <= 1 or len(jobs) <= 1:
        _init_worker(cfg, oracle_state)
        yield from map(_write, jobs)
        return
    with _pool(cfg, min(workers, len(jobs)), oracle_state) as pool:
        yield from pool.imap_unordered(_write, jobs)
