"""The cross-entropy method over action sequences (PlaNet's planner, Hafner et al. 2019, planet/control/planning.py).

Each step: ``candidates`` sequences of ``horizon`` actions are drawn from a diagonal Gaussian (per step and
axis, in units of each axis' largest step), made executable (each action within its largest step and the
command within the workspace, as the scene will execute them), rolled out by the model in one batch, and
scored by the task; the ``elites`` of lowest cost refit the Gaussian, ``iterations`` times. The first action
of the final mean is executed. The next step starts from this mean shifted by one (its last action
repeated) and the initial spread; the shifted mean, the null sequence and the last step's elites, shifted
(as iCEM, Pinneri et al. 2020, keeps them), are among its first candidates. With ``population_decay`` > 1 the
later iterations, which refine around the elites, draw fewer candidates (iCEM's decay of the population).
PlaNet's budget is 1000 candidates, 100 elites, 10 iterations, horizon 12; configs/control/*.yaml scale it
down to the 100 ms a step has on the 2-core CPU.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from torch import Tensor

from vtp.control.config import PlannerConfig
from vtp.control.models import Outcome
from vtp.control.scene import Reading


def executable(actions: Tensor, command: np.ndarray, max_step: np.ndarray, low: np.ndarray, high: np.ndarray) -> Tensor:
    """[N, H, 3] actions as the scene executes them from ``command`` (Scene.clip, step by step): each within
    ``max_step``, and the command they add up to within [low, high] at every step."""
    step, lo, hi = (torch.as_tensor(v, dtype=actions.dtype) for v in (max_step, low, high))
    acts = torch.maximum(torch.minimum(actions, step), -step)
    out, cmd = torch.empty_like(acts), torch.as_tensor(command, dtype=actions.dtype).expand(len(acts), -1)
    for k in range(acts.shape[1]):
        nxt = torch.maximum(torch.minimum(cmd + acts[:, k], hi), lo)
        out[:, k], cmd = nxt - cmd, nxt
    return out


Cost = Callable[[Outcome, Tensor], Tensor]  # (outcome, actions [N, H, 3]) -> cost [N]


class CEMPlanner:
    def __init__(self, cfg: PlannerConfig, max_step, low, high, seed: int = 0):
        self.cfg = cfg
        self.max_step = np.asarray(max_step, dtype=np.float64)
        self.low, self.high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
        self.generator = torch.Generator().manual_seed(seed)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """A new episode: no plan to warm-start from."""
        if seed is not None:
            self.generator.manual_seed(seed)
        self.mean = torch.zeros(self.cfg.horizon, 3, dtype=torch.float64)  # in units of max_step
        self.kept = torch.zeros(0, self.cfg.horizon, 3, dtype=torch.float64)  # last step's elites, shifted

    def plan(self, model, reading: Reading, cost: Cost) -> tuple[np.ndarray, dict]:
        """The action to execute now, and the plan's figures (its predicted cost, the candidates scored)."""
        cfg, scale = self.cfg, torch.as_tensor(self.max_step)
        mean = self.mean.clone()
        std = torch.full_like(mean, cfg.init_std)
        best_cost = float("inf")
        for i in range(cfg.iterations):
            n = cfg.population(i)
            noise = torch.randn((n, cfg.horizon, 3), generator=self.generator, dtype=torch.float64)
            units = (mean + std * noise).clamp(-1.0, 1.0)
            units[0] = mean  # the warm start itself, then the null sequence (hold still)
            if n > 2:
                units[1] = 0.0
            if i == 0 and len(self.kept):  # and the last step's elites, shifted (as iCEM keeps them)
                kept = self.kept[: max(0, n - 2)]
                units[2:2 + len(kept)] = kept
            actions = executable(units * scale, reading.command, self.max_step, self.low, self.high)
            costs = cost(model.rollout(reading, actions), actions).double()
            if costs.dim() == 2:  # an ensemble's members: the mean cost over them (PETS)
                costs = costs.mean(0)
            costs = torch.nan_to_num(costs, nan=float("inf"))
            elite = torch.topk(-costs, cfg.elites).indices
            best_cost = min(best_cost, float(costs[elite[0]]))
            chosen = actions[elite] / scale
            mean = chosen.mean(0)
            std = chosen.std(0, unbiased=False).clamp_min(cfg.min_std) if cfg.elites > 1 else std.clamp_min(cfg.min_std)
        first = executable((mean[:1] * scale)[None], reading.command, self.max_step, self.low, self.high)[0, 0]
        self.mean = torch.cat([mean[1:], mean[-1:]])  # shifted by one, for the next step
        self.kept = torch.cat([chosen[:, 1:], chosen[:, -1:]], dim=1)
        return first.numpy(), {"cost": best_cost, "evaluated": cfg.evaluated()}
