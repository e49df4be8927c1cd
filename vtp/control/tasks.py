"""The two tasks: each draws its goal for an episode, scores predicted outcomes for the planner, and judges
each executed step from the true sensors.

- ``touch``: link ``link`` onto the chosen box, its force within target ± tolerance for ``hold_steps``
  consecutive steps (1 s). Success needs the link within ``contact_distance`` of that box and the boxes' part
  of the link's force in the band. The cost: the link's distance to the box (forward kinematics of the
  predicted proprioception, the box where it is now), the link's predicted force against the target, the
  other links' force above ``other_limit``, and (``contact_weight``) the link predicted out of contact.
- ``avoid``: the arm from a start pose to a goal pose (both low, clear of the boxes) with no link's force
  above ``force_limit`` on the way.
  The cost: the distance to the goal in steps, the predicted force above ``margin`` x the limit,
  (``contact_weight``) the links predicted in contact, and (``proximity_weight``) the links predicted within
  ``proximity_margin`` of a box after each step: by a next-distance head where the model has one, else by a
  distance head on each predicted state (docs/results/control/foresight: that one detects a touch from the
  finger's bend, which a rollout's predicted finger does not show; docs/results/control/next_distance).

Every controller is given the same goal: the chosen box's pose now (touch) or the goal pose (avoid).

Where the model predicts each link's force as a Gaussian (a variance head: ``Outcome.force_std``), both tasks
score the expected cost under it, its spread times ``uncertainty`` (ControlConfig.force_uncertainty; closed
forms, ``expected_square`` and ``expected_excess_square``), in place of the cost of the mean: an
action whose outcome the model is unsure of costs its spread too, so the planner prefers the contacts the
model can predict to those it merely predicts in its favour.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from vtp.control.config import AvoidConfig, TouchConfig
from vtp.control.kinematics import box_distance, link_box_distance
from vtp.control.models import Outcome
from vtp.control.scene import Reading, Scene
from vtp.sim.layout import ARM_JOINTS

GOAL_DRAWS = 200  # tries for an avoid goal clear of every box
GATE = 0.01  # m: touch counts a link's force toward the target only this close to the box


@dataclass
class Judgement:
    value: float  # the force the task is about (N): the chosen link's (touch) or the largest link's (avoid)
    ok: bool  # this step counts toward success
    done: bool  # the episode ends here
    success: bool


def task_rng(seed: int, episode: int) -> np.random.Generator:
    """The goal's randomness: apart from the scene's (vtp.sim.episode.episode_rng draws the boxes)."""
    return np.random.default_rng(np.random.SeedSequence([seed, episode, 1]))


def expected_square(mean: Tensor, std: Tensor | None, target: float) -> Tensor:
    """E[(X - target)^2] for X ~ N(mean, std^2); (mean - target)^2 where std is None."""
    square = (mean - target) ** 2
    return square if std is None else square + std ** 2


def expected_excess_square(mean: Tensor, std: Tensor | None, limit: float) -> Tensor:
    """E[max(X - limit, 0)^2] for X ~ N(mean, std^2): (d^2 + s^2) Phi(d/s) + d s phi(d/s), d = mean - limit;
    max(d, 0)^2 where std is None."""
    d = mean - limit
    if std is None:
        return d.clamp_min(0) ** 2
    s = std.clamp_min(1e-9)
    u = d / s
    cdf = 0.5 * (1.0 + torch.erf(u / math.sqrt(2.0)))
    pdf = torch.exp(-0.5 * u ** 2) / math.sqrt(2.0 * math.pi)
    return (d ** 2 + s ** 2) * cdf + d * s * pdf


def effort(actions: Tensor, max_step: np.ndarray) -> Tensor:
    """[N]: the sum of squared actions over the horizon, each axis in units of its largest step."""
    return ((actions.double() / torch.as_tensor(max_step)) ** 2).sum((-1, -2))


class OutcomeScoring:
    """What a task's cost reads of a predicted Outcome: ``reads``, its optional fields that the cost scores
    (a learned model computes those alone), and ``spread``, ``uncertainty`` times the force's standard
    deviation, or None (the mean's cost) where the model has no variance head or ``uncertainty`` is 0."""

    uncertainty: float = 1.0

    @property
    def reads(self) -> frozenset[str]:
        fields = {"contact"} if self.cfg.contact_weight > 0 else set()
        if self.uncertainty > 0:
            fields.add("force_std")
        return frozenset(fields)

    def spread(self, outcome: Outcome) -> Tensor | None:
        if outcome.force_std is None or self.uncertainty == 0:
            return None
        return self.uncertainty * outcome.force_std.double()


class TouchTask(OutcomeScoring):
    name = "touch"

    def __init__(self, cfg: TouchConfig, scene: Scene, uncertainty: float = 1.0):
        self.cfg, self.scene, self.uncertainty = cfg, scene, uncertainty
        self.finger = scene.cfg.finger

    def describe(self, max_steps: int) -> str:
        c = self.cfg
        return (f"touch: finger link {c.link} (19 is the tip) onto the heaviest box whose top is at most "
                f"{c.max_box_top} m high, its force from the boxes within {c.target_force} ± {c.tolerance} N for "
                f"{c.hold_steps} consecutive steps ({c.hold_steps / 10:g} s), within {max_steps} steps.")

    def start(self, seed: int, episode: int, reading: Reading) -> tuple[dict, Reading]:
        """Choose the box: the heaviest whose top is at most max_box_top (else the lowest); the arm starts where
        the data's episodes start."""
        boxes = self.scene.boxes
        low = [i for i, b in enumerate(boxes) if 2 * b.half_extents[2] <= self.cfg.max_box_top]
        self.box = (max(low, key=lambda i: boxes[i].mass) if low
                    else min(range(len(boxes)), key=lambda i: boxes[i].half_extents[2]))
        self.held = 0
        self.update()
        b = boxes[self.box]
        return {"box": self.box, "mass": b.mass, "half_extents": list(b.half_extents), "top": 2 * b.half_extents[2],
                "centre": self.centre.tolist(), "link": self.cfg.link, "target_force": self.cfg.target_force}, reading

    def update(self) -> None:
        """The chosen box's pose now (boxes move when pushed)."""
        self.centre, self.quat = self.scene.box_pose(self.box)
        self.half_extents = self.scene.boxes[self.box].half_extents

    def cost(self, outcome: Outcome, actions: Tensor) -> Tensor:
        c, link = self.cfg, self.cfg.link
        distance = link_box_distance(outcome.proprio.double(), self.finger, link, self.centre, self.quat,
                                     self.half_extents)
        force, std = outcome.force.double(), self.spread(outcome)

        def others(x: Tensor) -> Tensor:
            return torch.cat([x[..., :link], x[..., link + 1:]], dim=-1)

        # only force at the box counts toward the target: the link's predicted force fades out over the
        # first GATE of predicted distance (a model that predicts force away from the box is not rewarded)
        on_box = (1.0 - distance / GATE).clamp_min(0.0)
        on_target = expected_square(on_box * force[..., link], None if std is None else on_box * std[..., link],
                                    c.target_force)
        over = expected_excess_square(others(force), None if std is None else others(std), c.other_limit)
        step = (c.distance_weight * distance / 0.01
                + c.force_weight * on_target / c.tolerance ** 2
                + c.other_weight * over.sum(-1) / c.tolerance ** 2)
        if outcome.contact is not None and c.contact_weight > 0:
            step = step + c.contact_weight * (1.0 - outcome.contact[..., link].double())
        return step.sum(-1) + c.action_weight * effort(actions, self.scene.max_step)

    def value_of(self, force):
        """The force the task is about, from per-link forces [..., links]: the chosen link's."""
        return force[..., self.cfg.link]

    def judge(self, reading: Reading, step: int) -> Judgement:
        c = self.cfg
        value = float(reading.object_force[c.link])
        on_box = self.scene.link_near_box(c.link, self.box, c.contact_distance)
        ok = on_box and abs(value - c.target_force) <= c.tolerance
        self.held = self.held + 1 if ok else 0
        success = self.held >= c.hold_steps
        return Judgement(value, ok, success, success)

    def force_error(self, values: list[float]) -> float:
        """Mean |force - target| (N) over the episode's last hold_steps steps (the hold, for a success)."""
        tail = values[-self.cfg.hold_steps:]
        return float(np.mean(np.abs(np.array(tail) - self.cfg.target_force)))

    def band(self) -> tuple[float, float]:
        return self.cfg.target_force - self.cfg.tolerance, self.cfg.target_force + self.cfg.tolerance


class AvoidTask(OutcomeScoring):
    name = "avoid"

    def __init__(self, cfg: AvoidConfig, scene: Scene, uncertainty: float = 1.0):
        self.cfg, self.scene, self.uncertainty = cfg, scene, uncertainty
        self.finger = scene.cfg.finger

    def _clear(self, goal: np.ndarray) -> float:
        """The straight finger hanging at arm pose ``goal``: its least distance to any box (m)."""
        q1, q2, q3 = goal
        heights = np.linspace(q2 - self.scene.finger_length, q2, 16)
        points = torch.as_tensor(np.stack([np.full(16, q3 * math.cos(q1)), np.full(16, q3 * math.sin(q1)), heights],
                                          -1))
        gaps = [float(box_distance(points, *self.scene.box_pose(i), b.half_extents).min())
                for i, b in enumerate(self.scene.boxes)]
        return min(gaps, default=math.inf) - self.finger.link_radius

    def describe(self, max_steps: int) -> str:
        c = self.cfg
        return (f"avoid: the arm between two poses at least {c.min_steps} steps apart (each hangs the tip "
                f"{c.goal_height[0]}-{c.goal_height[1]} m above the ground, the finger {c.clearance} m clear of the "
                f"boxes; the arm is placed at the first and settles), to within {c.tolerance} (rad, m, m) "
                "of the second, "
                f"with no finger link's force above {c.force_limit} N on the way, within {max_steps} steps.")

    def _draw(self, rng: np.random.Generator) -> np.ndarray:
        """An arm pose that hangs the tip goal_height above the ground, clearance clear of every box."""
        s = self.scene
        for _ in range(GOAL_DRAWS):
            height = rng.uniform(*self.cfg.goal_height)
            pose = np.array([rng.uniform(s.low[0], s.high[0]), height + s.finger_length,
                             rng.uniform(s.low[2], s.high[2])])
            pose = np.clip(pose, s.low, s.high)
            if self._clear(pose) >= self.cfg.clearance:
                break
        return pose

    def start(self, seed: int, episode: int, reading: Reading) -> tuple[dict, Reading]:
        """Draw the start and the goal (at least min_steps apart), and place the arm at the start."""
        rng, s = task_rng(seed, episode), self.scene
        start = self._draw(rng)
        for _ in range(GOAL_DRAWS):
            goal = self._draw(rng)
            if np.max(np.abs(goal - start) / s.max_step) >= self.cfg.min_steps:
                break
        self.goal, self.peak, self.violated = goal, 0.0, False
        reading = s.place(start)
        return {"start": start.tolist(), "goal": goal.tolist(), "clearance": [self._clear(start), self._clear(goal)],
                "force_limit": self.cfg.force_limit}, reading

    def update(self) -> None:
        pass

    @property
    def reads(self) -> frozenset[str]:
        return super().reads | ({"distance"} if self.cfg.proximity_weight > 0 else set())

    def cost(self, outcome: Outcome, actions: Tensor) -> Tensor:
        c = self.cfg
        scale = torch.as_tensor(self.scene.max_step)
        arm = outcome.proprio[..., ARM_JOINTS].double()
        to_go = ((arm - torch.as_tensor(self.goal)).abs() / scale).sum(-1)
        over = expected_excess_square(outcome.force.double(), self.spread(outcome), c.margin * c.force_limit)
        step = c.goal_weight * to_go + c.force_weight * over.sum(-1) / 0.01
        if outcome.contact is not None and c.contact_weight > 0:
            step = step + c.contact_weight * outcome.contact.double().sum(-1)
        if outcome.distance is not None and c.proximity_weight > 0:
            near = (1.0 - outcome.distance.double() / c.proximity_margin).clamp_min(0.0)
            step = step + c.proximity_weight * (near ** 2).sum(-1)
        return step.sum(-1) + c.action_weight * effort(actions, self.scene.max_step)

    def value_of(self, force):
        """The force the task is about, from per-link forces [..., links]: the largest link's."""
        return force.max(-1) if isinstance(force, np.ndarray) else force.max(-1).values

    def judge(self, reading: Reading, step: int) -> Judgement:
        value = float(reading.force.max())
        self.peak = max(self.peak, value)
        self.violated = self.violated or value > self.cfg.force_limit
        reached = bool(np.all(np.abs(reading.proprio[ARM_JOINTS] - self.goal) <= np.array(self.cfg.tolerance)))
        success = reached and not self.violated
        return Judgement(value, not self.violated, reached or self.violated, success)

    def force_error(self, values: list[float]) -> float:
        """How far the episode's largest link force went above the limit (N; 0 within it)."""
        return max(0.0, max(values, default=0.0) - self.cfg.force_limit)

    def band(self) -> tuple[float, float]:
        return 0.0, self.cfg.force_limit


def make_task(cfg, scene: Scene):
    """The task named by a ControlConfig, on ``scene``."""
    if cfg.task == "touch":
        return TouchTask(cfg.touch, scene, cfg.force_uncertainty)
    return AvoidTask(cfg.avoid, scene, cfg.force_uncertainty)
