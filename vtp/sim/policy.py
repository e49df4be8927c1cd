"""Random actuation that covers the cylindrical workspace: bounded-speed moves between random waypoints."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from vtp.sim.config import ArmConfig, PolicyConfig


class WaypointPolicy:
    def __init__(self, arm: ArmConfig, cfg: PolicyConfig, rng: np.random.Generator,
                 targets: Callable[[], list[tuple[float, float, float]]] | None = None):
        """``targets`` gives, per box now, its (x, y) and the q2 at which the hanging tip meets its top
        (Simulation.box_targets); ``cfg.object_bias`` of the waypoints are drawn over them."""
        self.low = np.array([arm.q1_range[0], arm.q2_range[0], arm.q3_range[0]])
        self.high = np.array([arm.q1_range[1], arm.q2_range[1], arm.q3_range[1]])
        self.cfg, self.rng, self.targets = cfg, rng, targets
        self.max_step, self.noise = np.array(cfg.max_step), np.array(cfg.noise)
        self.dwell = 0  # intervals left to hold at the current waypoint, once reached
        self.waypoint, self.age = self._draw(), 0

    def _draw(self) -> np.ndarray:
        point = self._point()
        if self.cfg.dwell_prob > 0:  # no draw without dwells: such a config replays the stream it always had
            low, high = self.cfg.dwell_steps
            self.dwell = int(self.rng.integers(low, high + 1)) if self.rng.random() < self.cfg.dwell_prob else 0
        return point

    def _point(self) -> np.ndarray:
        point = self.rng.uniform(self.low, self.high)
        if self.rng.random() < self.cfg.low_bias:  # press down: most contacts happen low
            point[1] = self.rng.uniform(self.low[1], (self.low[1] + self.high[1]) / 2)
        # reach for a box: the waypoint's q1 and q3 put the finger over a box's current centre, plus a jitter
        # of up to object_jitter (m) each way; its height stays the draw above. No draw at all when the bias
        # is 0, so that a scene without it replays the random stream of the plain policy.
        if self.cfg.object_bias > 0 and self.targets is not None and self.rng.random() < self.cfg.object_bias:
            targets = self.targets()
            if targets:
                x, y, touch = targets[int(self.rng.integers(len(targets)))]
                x, y = np.array([x, y]) + self.rng.uniform(-self.cfg.object_jitter, self.cfg.object_jitter, size=2)
                point[0], point[2] = math.atan2(y, x), math.hypot(x, y)
                # press the tip on the box's top: the height from the box, pushed in by a drawn depth
                if self.cfg.press_prob > 0 and self.rng.random() < self.cfg.press_prob:
                    point[1] = touch - self.rng.uniform(*self.cfg.press_depth)
                point = np.clip(point, self.low, self.high)
        return point

    def __call__(self, command: np.ndarray) -> np.ndarray:
        """The next action: a change of the commanded (q1, q2, q3) that keeps it inside the workspace."""
        reached = np.all(np.abs(self.waypoint - command) < self.max_step / 2)
        if reached and self.dwell > 0:
            self.dwell -= 1
            return np.zeros(3, dtype=np.float32)
        if self.age >= self.cfg.patience or reached:
            self.waypoint, self.age = self._draw(), 0
        self.age += 1
        if self.rng.random() < self.cfg.hold_prob:
            return np.zeros(3, dtype=np.float32)
        step = np.clip(self.waypoint - command, -self.max_step, self.max_step)
        step = step + self.rng.normal(0, self.noise)
        return (np.clip(command + step, self.low, self.high) - command).astype(np.float32)
