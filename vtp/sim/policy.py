"""Random actuation that covers the cylindrical workspace: bounded-speed moves between random waypoints."""

from __future__ import annotations

import numpy as np

from vtp.sim.config import ArmConfig, PolicyConfig


class WaypointPolicy:
    def __init__(self, arm: ArmConfig, cfg: PolicyConfig, rng: np.random.Generator):
        self.low = np.array([arm.q1_range[0], arm.q2_range[0], arm.q3_range[0]])
        self.high = np.array([arm.q1_range[1], arm.q2_range[1], arm.q3_range[1]])
        self.cfg, self.rng = cfg, rng
        self.max_step, self.noise = np.array(cfg.max_step), np.array(cfg.noise)
        self.waypoint, self.age = self._draw(), 0

    def _draw(self) -> np.ndarray:
        point = self.rng.uniform(self.low, self.high)
        if self.rng.random() < self.cfg.low_bias:  # press down: most contacts happen low
            point[1] = self.rng.uniform(self.low[1], (self.low[1] + self.high[1]) / 2)
        return point

    def __call__(self, command: np.ndarray) -> np.ndarray:
        """The next action: a change of the commanded (q1, q2, q3) that keeps it inside the workspace."""
        if self.age >= self.cfg.patience or np.all(np.abs(self.waypoint - command) < self.max_step / 2):
            self.waypoint, self.age = self._draw(), 0
        self.age += 1
        if self.rng.random() < self.cfg.hold_prob:
            return np.zeros(3, dtype=np.float32)
        step = np.clip(self.waypoint - command, -self.max_step, self.max_step)
        step = step + self.rng.normal(0, self.noise)
        return (np.clip(command + step, self.low, self.high) - command).astype(np.float32)
