"""Planning time per control step of `vtp control`'s learned planner, against its 100 ms budget (10 Hz).

Each task's CEM budget (configs/control/TASK.yaml) plans from a real reading of the data scene, with the
recipe's models (proprio + velocity, and vision_prop with its frame held, also with a variance head, whose
expected cost the tasks then score; untrained weights: the time does not depend on them), on one thread
(`--threads`: as many as `vtp control --threads` gives the planner).
Three ways to roll the candidates out are timed side by side: the torch loop over the PerceptionCVAE in
standardised units that `vtp control` uses (vtp.control.models.LearnedModel, on an inference copy whose linear
layers store their weights transposed: vtp.model.blocks.PackedLinear), the same loop on the checkpoint's own
nn.Linear layers, and the same feedback through ``vtp.Predictor.predict`` in physical units (its checks on
every call). ``--population_decay`` times each budget with iCEM's decaying population as well.

    python benchmarks/bench_control.py [--rounds 5] [--calls 10] [--threads 1] [--population_decay 2]
    python benchmarks/bench_control.py --smoke [--scene tests/conf/data_tiny.yaml]   # tiny budgets: that it runs
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import torch
from timing import round_medians

from vtp.control.config import load_control_config
from vtp.control.loop import scene_config
from vtp.control.models import LearnedModel, Outcome
from vtp.control.planner import CEMPlanner
from vtp.control.scene import Scene
from vtp.control.tasks import make_task
from vtp.inference.predictor import Predictor
from vtp.model.cvae import CVAEConfig
from vtp.model.heads import Heads
from vtp.model.module import PerceptionModule
from vtp.sim.layout import FINGER

TARGET_MS = 100.0


class PredictorModel:
    """The learned model's feedback rollouts through vtp.Predictor (physical units, checked inputs)."""

    def __init__(self, predictor: Predictor):
        self.predictor = predictor

    def rollout(self, reading, actions):
        n, horizon = actions.shape[:2]
        proprio = torch.as_tensor(reading.proprio).expand(n, -1)
        velocity = torch.as_tensor(reading.velocity).expand(n, -1)
        extra = {}
        if "rgb" in self.predictor.inputs:
            extra["rgb"] = torch.as_tensor(reading.rgb).expand(n, -1, -1, -1)
        props, forces = [], []
        for k in range(horizon):
            out = self.predictor.predict(proprio=proprio, velocity=velocity, action=actions[:, k].float(), **extra)
            velocity, proprio = out["next_proprio"] - proprio, out["next_proprio"]
            props.append(proprio)
            forces.append(out["next_force"].clamp_min(0.0))
        return Outcome(torch.stack(props, 1), torch.stack(forces, 1))


def plan_ms(planner: CEMPlanner, model, reading, cost, rounds: int, calls: int, warmup: int = 2) -> tuple[float, float]:
    """Best and median round's median ms per planning step."""
    best, typical = round_medians(lambda: planner.plan(model, reading, cost), calls, rounds, warmup=warmup)
    return best * 1e3, typical * 1e3


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--calls", type=int, default=10)
    p.add_argument("--threads", type=int, default=1, help="torch threads (vtp control --threads; default: %(default)s)")
    p.add_argument("--population_decay", type=float, default=2.0,
                   help="also time each budget with this decay (planner.population_decay; 1: not)")
    p.add_argument("--scene", default=None, help="a data config whose scene to plan in (default: each task's)")
    p.add_argument("--smoke", action="store_true",
                   help="one call of one budget (16 candidates x 2 iterations, horizon 3) per model and way: "
                        "that it runs "
                        "(the test suite's)")
    a = p.parse_args()
    if a.smoke:
        a.rounds, a.calls, a.population_decay = 1, 1, 1
    torch.set_num_threads(a.threads)
    vision = ["vision", "proprio", "velocity"]
    models = {"proprio+velocity": (["proprio", "velocity"], {}), "vision_prop (held frame)": (vision, {}),
              "vision_prop, variance head": (vision, {"variance_weight": 1.0})}
    for task in ("touch", "avoid"):
        cfg = load_control_config(task, **({"scene": a.scene} if a.scene else {}))
        if a.smoke:
            cfg.planner = dataclasses.replace(cfg.planner, candidates=16, elites=4, iterations=2, horizon=3)
        scene = Scene(scene_config(cfg), render=True)
        try:
            reading = scene.reset(cfg.seed, 0)
            job = make_task(cfg, scene)
            _, reading = job.start(cfg.seed, 0, reading)
            reading = scene.step(np.array([0.05, -0.01, 0.01]))
            budgets = [cfg.planner]
            if a.population_decay != 1:
                budgets.append(dataclasses.replace(cfg.planner, population_decay=a.population_decay))
            for b in budgets:
                print(f"{task}: {b.describe()}")
                for label, (inputs, heads) in models.items():
                    # with the configs' contact head, which the rollouts compute where the task's cost reads it
                    # (job.reads)
                    network = CVAEConfig(inputs, ["proprio", "force"], heads=Heads(contact_weight=1.0, **heads))
                    module = PerceptionModule(network, layout=FINGER.to_json()).eval()
                    predictor = Predictor(module, check_units=False)
                    times = {}
                    for way, model in (("torch loop", LearnedModel(predictor, reads=job.reads)),
                                       ("nn.Linear", LearnedModel(predictor, reads=job.reads, packed=False)),
                                       ("Predictor", PredictorModel(predictor))):
                        planner = CEMPlanner(b, scene.max_step, scene.low, scene.high)
                        times[way] = plan_ms(planner, model, reading, job.cost, a.rounds, a.calls, 0 if a.smoke else 2)
                    best, typical = times["torch loop"]
                    print(f"  {label:26s} {best:6.1f} ms/step (median round {typical:5.1f}), "
                          f"{'met' if best <= TARGET_MS else 'MISSED'} <= {TARGET_MS:g} ms; nn.Linear layers "
                          f"{times['nn.Linear'][0] / best:4.2f}x, via Predictor "
                          f"{times['Predictor'][0] / best:4.2f}x the time")
        finally:
            scene.close()


if __name__ == "__main__":
    main()
