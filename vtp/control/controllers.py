"""The controllers compared on each task: each turns the reading now into the next action (q1, q2, q3 change).

- ``learned``: the CEM planner with the checkpoint's feedback rollouts as its model.
- ``privileged``: the same planner with the simulator itself as its model (a smaller budget: it is slow).
- ``random``: uniform random actions within each axis' largest step.
- ``reactive``: hand-written rules on the true force sensor and the task's goal (below).
"""

from __future__ import annotations

import math

import numpy as np

from vtp.control.planner import CEMPlanner
from vtp.control.scene import Reading, Scene
from vtp.control.tasks import AvoidTask, TouchTask
from vtp.sim.robot import FINGER_MOUNT


def toward(command: np.ndarray, target: np.ndarray, max_step: np.ndarray) -> np.ndarray:
    """The largest step from ``command`` toward ``target``, each axis within its largest step."""
    return np.clip(target - command, -max_step, max_step)


class PlannerController:
    def __init__(self, name: str, planner: CEMPlanner, model, task):
        self.name, self.planner, self.model, self.task = name, planner, model, task
        self.last: dict = {}

    def reset(self, seed: int, episode: int) -> None:
        self.planner.reset(seed=seed * 100_003 + episode)
        if hasattr(self.model, "reset"):  # a model that tracks the episode's readings (OffsetCorrected)
            self.model.reset()

    def act(self, reading: Reading) -> np.ndarray:
        action, self.last = self.planner.plan(self.model, reading, self.task.cost)
        return action


class RandomController:
    name = "random"

    def __init__(self, scene: Scene):
        self.max_step = scene.max_step

    def reset(self, seed: int, episode: int) -> None:
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, episode, 2]))

    def act(self, reading: Reading) -> np.ndarray:
        return self.rng.uniform(-self.max_step, self.max_step)


class ReactiveTouch:
    """Up over a stand-off point beside the chosen box, on the side facing the finger; down until the link
    sits level with the box's top edge; then in toward the box's centre, the advance proportional to the
    link's force error (true force sensor): a soft finger bent over the edge gives a force that grows
    smoothly with the advance."""

    name = "reactive"
    SAFE = 0.02  # m above the box's top on the way over
    STANDOFF = 0.03  # m beyond the box's footprint
    BELOW_TOP = 0.012  # m: the link's lower end this far below the box's top
    GAIN = 0.04  # m of advance per N of force error
    MAX_ADVANCE = 0.006  # m per step

    def __init__(self, task: TouchTask, scene: Scene):
        self.task, self.scene = task, scene

    def reset(self, seed: int, episode: int) -> None:
        self.phase, self.point, self.direction = "over", None, None

    def _arm(self, xy: np.ndarray, q2: float) -> np.ndarray:
        return np.array([math.atan2(xy[1], xy[0]), q2, math.hypot(xy[0], xy[1])])

    def act(self, reading: Reading) -> np.ndarray:
        task, scene, cmd = self.task, self.scene, reading.command
        centre, half = task.centre[:2], task.half_extents
        top = task.centre[2] + half[2]
        if self.direction is None:  # from the box toward where the finger hangs now
            here = np.array([cmd[2] * math.cos(cmd[0]), cmd[2] * math.sin(cmd[0])])
            d = here - centre
            self.direction = d / max(np.linalg.norm(d), 1e-9)
            self.point = centre + self.direction * (math.hypot(half[0], half[1]) + self.STANDOFF)
        # q2 that hangs the link's lower end BELOW_TOP under the box's top (the mount, then links 0..link)
        low = top - self.BELOW_TOP + FINGER_MOUNT + (task.cfg.link + 1) * scene.cfg.finger.link_length
        if self.phase == "over":
            target = self._arm(self.point, min(top + self.SAFE + scene.finger_length, scene.high[1]))
            if np.all(np.abs(target[[0, 2]] - cmd[[0, 2]]) < 1e-3):
                self.phase = "down"
        if self.phase == "down":
            target = self._arm(self.point, low)
            if abs(target[1] - cmd[1]) < 1e-3:
                self.phase = "press"
        if self.phase == "press":
            error = task.cfg.target_force - float(reading.object_force[task.cfg.link])
            advance = float(np.clip(self.GAIN * error, -self.MAX_ADVANCE, self.MAX_ADVANCE))
            self.point = self.point - self.direction * advance
            target = self._arm(self.point, low)
        return toward(cmd, target, scene.max_step)


class ReactiveAvoid:
    """Straight toward the goal; when any link feels force above a quarter of the limit, stop going sideways
    and lift, and stay at the top height for a few steps after the last touch before descending again."""

    name = "reactive"
    TRIGGER = 0.25  # of the force limit
    LIFTED_STEPS = 5

    def __init__(self, task: AvoidTask, scene: Scene):
        self.task, self.scene = task, scene

    def reset(self, seed: int, episode: int) -> None:
        self.lifted = 0

    def act(self, reading: Reading) -> np.ndarray:
        task, scene, cmd = self.task, self.scene, reading.command
        touching = float(reading.force.max()) > self.TRIGGER * task.cfg.force_limit
        if touching:
            self.lifted = self.LIFTED_STEPS
            return np.array([0.0, scene.max_step[1], 0.0])
        target = task.goal.copy()
        if self.lifted > 0:
            self.lifted -= 1
            target[1] = scene.high[1]
        return toward(cmd, target, scene.max_step)


def reactive_controller(task, scene: Scene):
    return ReactiveTouch(task, scene) if isinstance(task, TouchTask) else ReactiveAvoid(task, scene)
