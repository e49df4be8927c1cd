"""Where the learned planner breaks avoid's force limit: replays a task's episodes with the planner and, at the
first step above 0.5 N, prints the link, its force and the boxes' part of it, what the model predicted one step
ahead for the action executed (force, and the distance head's distance of that link to the boxes), the measured
distance, the start pose's clearance and the executed action in units of each axis' largest step.

    python docs/results/control/foresight/violations.py CKPT configs/control/avoid.yaml SEED EPISODES
"""
import argparse

import numpy as np
import torch

from vtp.control.config import load_control_config
from vtp.control.loop import build_controllers, scene_config
from vtp.control.scene import Scene
from vtp.control.tasks import make_task
from vtp.inference.predictor import Predictor

p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
p.add_argument("ckpt")
p.add_argument("task", help="a control task config, e.g. configs/control/avoid.yaml")
p.add_argument("seed", type=int)
p.add_argument("episodes", type=int)
a = p.parse_args()
ck, task_yaml, seed, eps = a.ckpt, a.task, a.seed, a.episodes
torch.set_num_threads(1)
cfg = load_control_config(task_yaml, seed=seed, controllers=["learned"], force_uncertainty=0.0)
scene = Scene(scene_config(cfg), render=True)
task = make_task(cfg, scene)
ctl = build_controllers(cfg, scene, task, Predictor.from_checkpoint(ck))["learned"]
model = ctl.model
model.distance = True  # the distance head's prediction too, whatever the task's cost reads
for e in range(eps):
    _, reading = task.start(seed, e, scene.reset(seed, e))
    ctl.reset(seed, e)
    d0 = scene.sim.object_distance().min()
    for t in range(cfg.max_steps):
        a = np.asarray(ctl.act(reading))
        ex = scene.clip(reading.command, a)
        out = model.rollout(reading, torch.as_tensor(ex)[None, None])
        pd, pf = out.distance[0, 0].numpy(), out.force[0, 0].numpy()
        reading = scene.step(a)
        j = task.judge(reading, t)
        if reading.force.max() > 0.5:
            l = int(reading.force.argmax())
            print(f"ep {e} step {t}: link {l} force {reading.force[l]:.2f} "
                  f"(boxes {reading.object_force[l]:.2f}) pred {pf[l]:.2f}; "
                  f"dist true {scene.sim.object_distance()[l]*100:.1f} cm pred {pd[l]*100:.1f} cm; "
                  f"start clear {d0*100:.1f} cm; "
                  f"action/max {np.round(ex/scene.max_step,2)} q2 {reading.proprio[21]:.3f}")
            break
        if j.done:
            print(f"ep {e}: success={j.success} at step {t}"); break
