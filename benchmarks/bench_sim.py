"""Data generation against today's physics step (issue #14): one run, the reference and the new step interleaved.

Reference ("today"): vtp's first step, joint friction left to PyBullet's velocity motors (``reference_step``:
friction_model motor, 0.005 N m). New: the default config (Dahl's joint friction, no constraint rows).
Each is measured on the same scenes and policy seeds, episode by episode in alternating order, so that the
load of other jobs on the machine falls on both alike. In-process figures are CPU time of this process
(time.process_time), which other jobs on a shared machine disturb far less than wall time; the N-worker
run is wall time, with the CPU time its workers and the parent spent beside it.

- physics step: spring torques + stepSimulation, what every physics step costs (us); target new >= 2x faster;
- bare physics: samples/s of that alone (the same physics steps a sample needs, settling included);
- generation, 1 worker: `generate` in this process; target >= 0.8x its bare physics;
- generation, N workers: speed-up over 1 worker; target >= 0.8 N (pool start-up included, and shown); the
  CPU per sample of the workers against the one in-process worker, and the parent's: nothing serialises
  across workers when the parent's share is small and the workers' CPU per sample is the single worker's;
- `make data`: 500 x 100 samples with 2 workers, from the CPU per sample (an idle 2-core machine) and from
  the N-worker wall rate measured now; target <= 6 min on the 2-core machine;
- peak memory per worker (target < 500 MB), and the four behaviour checks of tests/test_physics.py.

    python benchmarks/bench_sim.py [--episodes 6] [--steps 40] [--workers 2] [--config configs/data/ground_heavy.yaml]
    python benchmarks/bench_sim.py --smoke [--config tests/conf/data_tiny.yaml]   # tiny sizes: that it runs

The scene is the default one (vtp/sim/config.py) unless --config names a data config.
"""

from __future__ import annotations

import argparse
import copy
import os
import resource
import sys
import tempfile
import time

import numpy as np

from vtp.data.config import load_data_config
from vtp.sim import behaviour
from vtp.sim._pybullet import pb
from vtp.sim.episode import Simulation, episode_rng
from vtp.sim.policy import WaypointPolicy

MAKE_DATA_SAMPLES = 500 * 100


def physics_seconds(sim_cfg, seed: int, episode: int, steps: int) -> tuple[float, int]:
    """Seconds of spring torques + stepSimulation over one episode's physics steps (settling included), and
    their number. The arm follows the policy, once per interval, so that the finger moves and touches things
    as in a real run; contacts, camera and flow are left out."""
    sim = Simulation(sim_cfg)
    rng = episode_rng(seed, episode)
    sim.reset(rng)
    policy = WaypointPolicy(sim_cfg.arm, sim_cfg.policy, rng, targets=sim.box_targets)
    robot, client = sim.robot, sim.client
    start = time.process_time()
    for _ in range(sim_cfg.settle_steps):
        robot.apply_springs()
        pb.stepSimulation(physicsClientId=client)
    for _ in range(steps):
        sim.command = sim.command + policy(sim.command)
        robot.command(sim.command, duration=1.0 / sim_cfg.log_hz)
        for _ in range(sim_cfg.substeps):
            robot.apply_springs()
            pb.stepSimulation(physicsClientId=client)
    seconds = time.process_time() - start
    sim.close()
    return seconds, sim_cfg.settle_steps + steps * sim_cfg.substeps


def generation_seconds(cfg, workers: int) -> tuple[float, float, float]:
    """Wall seconds, CPU seconds of this process and CPU seconds of its finished children for `generate`."""
    # imported here: spawned workers re-import this script, and need only the simulator
    from vtp.data.writer import generate

    cfg = copy.deepcopy(cfg)
    cfg.workers = workers
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    with tempfile.TemporaryDirectory() as out:
        start, cpu = time.perf_counter(), time.process_time()
        generate(cfg, out, progress=False)
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, cpu, (after.ru_utime + after.ru_stime) - (children.ru_utime + children.ru_stime)


def _noop(_):
    return None


def pool_start_seconds(cfg, workers: int) -> float:
    from vtp.data.workers import _pool

    start = time.perf_counter()
    with _pool(cfg.sim, workers, oracle_state=False) as pool:
        pool.map(_noop, range(workers), chunksize=1)  # every worker has imported and connected PyBullet
        return time.perf_counter() - start


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=6)
    p.add_argument("--steps", type=int, default=40)
    p.add_argument("--workers", type=int, default=min(2, len(os.sched_getaffinity(0))))
    p.add_argument("--config", default=None, help="a data config whose scene to time (default: the defaults)")
    p.add_argument("--no-behaviour", action="store_true", help="skip the four behaviour checks (about 6 s)")
    p.add_argument("--smoke", action="store_true",
                   help="3 episodes x 3 steps, no behaviour checks: that it runs (the test suite's)")
    a = p.parse_args()
    if a.smoke:
        a.episodes, a.steps, a.no_behaviour = 3, 3, True
    new = load_data_config(a.config, episodes=a.episodes, steps=a.steps, min_shards=1, shard_size=a.steps)
    today = copy.deepcopy(new)
    today.sim = behaviour.reference_step(new.sim)
    steps = {"today": today, "new": new}
    samples = a.episodes * a.steps

    physics = {name: [0.0, 0] for name in steps}
    for e in range(a.episodes):  # interleaved, the order alternating: both see the same load
        for name in (("today", "new") if e % 2 == 0 else ("new", "today")):
            seconds, n = physics_seconds(steps[name].sim, new.seed, e, a.steps)
            physics[name][0] += seconds
            physics[name][1] += n
    step_us = {name: s / n * 1e6 for name, (s, n) in physics.items()}
    bare = {name: samples / physics[name][0] for name in steps}  # samples/s of the physics alone

    one = {}  # samples/s of CPU time, in this process
    for name in ("today", "new"):
        one[name] = samples / generation_seconds(steps[name], workers=1)[1]
    peak_one_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    start_up = pool_start_seconds(new, a.workers)
    wall, parent_cpu, workers_cpu = generation_seconds(new, workers=a.workers)
    many = samples / wall
    peak_worker_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    idle_min = MAKE_DATA_SAMPLES / (2 * one["new"]) / 60  # 2 workers, each at the in-process CPU rate
    loaded_min = MAKE_DATA_SAMPLES / many / 60 * (a.workers / 2 if a.workers != 2 else 1)

    cores = len(os.sched_getaffinity(0))
    print(f"machine: {sys.platform}, {cores} cores, load average {os.getloadavg()[0]:.1f} before the N-worker run; "
          f"{a.episodes} episodes x {a.steps} steps; scene {a.config or 'default'}; today = velocity-motor friction, "
          f"new = Dahl friction")
    print(f"physics step        : today {step_us['today']:6.0f} us   new {step_us['new']:6.0f} us   "
          f"new {step_us['today'] / step_us['new']:.2f}x faster (target >= 2.00)")
    print(f"bare physics        : today {bare['today']:6.1f} samples/s   new {bare['new']:6.1f} samples/s")
    print(f"generation, 1 worker: today {one['today']:6.1f} samples/s ({one['today'] / bare['today']:.2f}x its bare "
          f"physics)   new {one['new']:6.1f} samples/s ({one['new'] / bare['new']:.2f}x, target >= 0.80); "
          f"new/today {one['new'] / one['today']:.2f}x")
    print(f"generation, {a.workers} workers: new {many:6.1f} samples/s wall   "
          f"speed-up over 1 worker {many / one['new']:.2f}x "
          f"(target >= {0.8 * a.workers:.2f}; pool start-up {start_up:.1f} s included); CPU per sample: workers "
          f"{workers_cpu / samples * 1e3:.1f} ms (in-process worker {1e3 / one['new']:.1f} ms), parent "
          f"{parent_cpu / samples * 1e3:.2f} ms")
    print(f"make data, 2 workers: {idle_min:.1f} min on an idle 2-core machine (from the CPU per sample), "
          f"{loaded_min:.1f} min at the wall rate measured now (target <= 6 min)")
    print(f"peak memory         : {peak_worker_mb:.0f} MB per worker process (target < 500), "
          f"{peak_one_mb:.0f} MB in-process")
    if not a.no_behaviour:
        for name in ("today", "new"):
            cfg = steps[name].sim
            ring, rest, force = behaviour.ring_down(cfg), behaviour.rest_shape(cfg), behaviour.pressed_force(cfg)
            kick = behaviour.kick_decay(cfg)
            print(f"behaviour, {name:5s}  : ring-down {ring['seconds']:.2f} s, rest shape q0..q4 "
                  f"{np.round(rest[:5:2], 4).tolist()} rad, pressed link {int(np.argmax(force))} {force.max():.4f} N, "
                  f"2 s after a zig-zag kick {kick:.2f} rad/s")


if __name__ == "__main__":
    main()
