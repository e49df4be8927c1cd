"""Planning time per step of the learned planner, budgets and rollout code side by side in one process.

The planners plan in turn from the same readings (a real avoid episode of seed 1, the arm driven by small
steps between them, the scene stepped as the loop steps it), so a machine that speeds up or slows down
meanwhile slows them alike; each prints its median ms per step and its ratio to the first.

    python docs/results/control/planning_time/ab_timing.py CKPT [--rounds 6] [--threads 1]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import torch

from vtp.control.config import load_control_config
from vtp.control.loop import scene_config
from vtp.control.models import LearnedModel
from vtp.control.planner import CEMPlanner
from vtp.control.scene import Scene
from vtp.control.tasks import make_task
from vtp.inference.loading import load_model
from vtp.inference.predictor import Predictor
from vtp.model.checkpoint import read_checkpoint


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("ckpt")
    p.add_argument("--rounds", type=int, default=6)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    cfg = load_control_config("avoid_foresight", force_uncertainty=0)
    base = dataclasses.replace(cfg.planner, horizon=8, population_decay=1.0)
    scene = Scene(scene_config(cfg), render=True)
    try:
        job = make_task(cfg, scene)
        _, reading = job.start(cfg.seed, 0, scene.reset(cfg.seed, 0))
        readings = [reading] + [scene.step(np.array([0.02, -0.005, 0.005])) for _ in range(8)]
        predictor = Predictor(load_model(a.ckpt, read_checkpoint(a.ckpt)))
        packed, plain = (LearnedModel(predictor, reads=job.reads, packed=k) for k in (True, False))
        ways = {f"nn.Linear layers, {base.describe()}": (plain, base),
                f"packed layers, {base.describe()}": (packed, base),
                f"packed layers, {dataclasses.replace(base, population_decay=2.0).describe()}":
                    (packed, dataclasses.replace(base, population_decay=2.0)),
                f"packed layers, {cfg.planner.describe()} (avoid_foresight.yaml)": (packed, cfg.planner)}
        times = {w: [] for w in ways}
        for _ in range(a.rounds):
            for way, (model, budget) in ways.items():
                planner = CEMPlanner(budget, scene.max_step, scene.low, scene.high)
                planner.plan(model, readings[0], job.cost)  # the warm start, as after an episode's first step
                for r in readings[1:]:
                    start = time.perf_counter()
                    planner.plan(model, r, job.cost)
                    times[way].append(time.perf_counter() - start)
        first = np.median(next(iter(times.values())))
        for way, t in times.items():
            print(f"{way:72s} {np.median(t) * 1e3:6.1f} ms/step (p90 {np.percentile(t, 90) * 1e3:6.1f}), "
                  f"{np.median(t) / first:4.2f}x the first")
    finally:
        scene.close()


if __name__ == "__main__":
    main()
