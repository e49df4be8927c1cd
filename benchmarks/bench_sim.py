"""Data generation speed against bare physics, the 2-worker speed-up, and peak memory per worker.

Reference: the same scenes stepped with stepSimulation alone (arm commands kept, once per interval, so that
the finger moves and touches things as it does in the real run), same number of physics steps.
Targets (issue #2): per-worker generation >= 0.7x bare physics; 2 workers >= 1.8x one; < 500 MB per worker.

    python benchmarks/bench_sim.py [--episodes 6] [--steps 40] [--config configs/data/ground_heavy.yaml]

The scene is the default one (vtp/sim/config.py) unless --config names a data config.
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time

import pybullet as pb

from vtp.data.config import load_data_config
from vtp.sim.episode import Simulation, episode_rng
from vtp.sim.policy import WaypointPolicy


def bare_physics_seconds(cfg, episodes: int, steps: int) -> float:
    sim = Simulation(cfg.sim)
    total = 0.0
    for e in range(episodes):
        rng = episode_rng(cfg.seed, e)
        sim.reset(rng)
        policy = WaypointPolicy(cfg.sim.arm, cfg.sim.policy, rng, targets=sim.box_positions)
        start = time.perf_counter()
        for _ in range(cfg.sim.settle_steps):
            pb.stepSimulation(physicsClientId=sim.client)
        for _ in range(steps):
            sim.command = sim.command + policy(sim.command)
            sim.robot.command(sim.command, duration=1.0 / cfg.sim.log_hz)
            for _ in range(cfg.sim.substeps):
                pb.stepSimulation(physicsClientId=sim.client)
        total += time.perf_counter() - start
    sim.close()
    return total


def generation_seconds(cfg, workers: int) -> float:
    # imported here: spawned workers re-import this script, and must not pay for torch (webdataset imports it)
    from vtp.data.writer import generate

    cfg.workers = workers
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        generate(cfg, out, progress=False)
        return time.perf_counter() - start


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=6)
    p.add_argument("--steps", type=int, default=40)
    p.add_argument("--config", default=None, help="a data config whose scene to time (default: the defaults)")
    a = p.parse_args()
    cfg = load_data_config(a.config, episodes=a.episodes, steps=a.steps, min_shards=1, shard_size=10_000)
    samples = a.episodes * a.steps

    bare = bare_physics_seconds(cfg, a.episodes, a.steps)
    one = generation_seconds(cfg, workers=1)
    peak_one_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    two = generation_seconds(cfg, workers=2)
    peak_worker_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024

    print(f"machine: {sys.platform}, {len(__import__('os').sched_getaffinity(0))} cores; {a.episodes} episodes x {a.steps} steps; scene {a.config or 'default'}")
    print(f"bare physics        : {samples / bare:8.1f} samples/s ({bare / samples / cfg.sim.substeps * 1e6:.0f} us per physics step)")
    print(f"generation, 1 worker: {samples / one:8.1f} samples/s   ratio to bare physics {bare / one:.2f}x (target >= 0.70)")
    print(f"generation, 2 worker: {samples / two:8.1f} samples/s   speed-up over 1 worker {one / two:.2f}x (target >= 1.80)")
    print(f"peak memory         : {peak_worker_mb:.0f} MB per worker process (target < 500), {peak_one_mb:.0f} MB in-process")


if __name__ == "__main__":
    main()
