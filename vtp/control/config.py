"""What `vtp control` runs: the task, its episodes, the controllers and the planners' budgets (configs/control/).

Loaded strictly through vtp.core.config: an unknown key or an impossible value names itself and its file.
Lengths in m, angles in rad, forces in N, time in 10 Hz steps (0.1 s).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from vtp.core.config import ConfigError, load_config, ranged
from vtp.core.layout import Layout
from vtp.data.config import MAX_SEED
from vtp.sim.layout import FINGER

# The most a config (or the command line) may ask for, far beyond configs/control's: episodes, their steps and
# the planner's rollouts each cost time in proportion.
MAX_EPISODES = 10_000  # per controller
MAX_STEPS = 10_000  # per episode: 1000 s at 10 Hz
MAX_CANDIDATES = 100_000  # rolled out together in one batch per iteration
MAX_ITERATIONS = 100
MAX_HORIZON = 1000  # steps ahead: 100 s
MAX_FORCE_UNCERTAINTY = 100.0  # on the predicted spread: far above 1 (the default), where the spread alone ranks plans


class ControlError(ValueError):
    """A run that cannot go ahead as asked (a model the planner cannot use, a missing checkpoint)."""


def require_default_finger(layout: Layout, what: str) -> None:
    """ControlError unless ``layout`` has the sizes of the default scene's finger (vtp.sim.layout.FINGER), which
    the tasks, their kinematics and the controllers are written for; ``what`` starts the line ("CKPT was
    trained on")."""
    if differences := layout.differences(FINGER):
        raise ControlError(f"{what} {layout.describe()}; vtp control's tasks are written for the simulated "
                           f"{len(FINGER.force)}-link finger of the default scene ({'; '.join(differences)})")


CONTROLLERS = ("learned", "random", "reactive", "privileged")
CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs" / "control"  # the repository's task yamls


@dataclass
class PlannerConfig:
    """The cross-entropy method (PlaNet's planner): ``candidates`` action sequences of ``horizon`` steps are
    drawn from a Gaussian per step and axis, the ``elites`` of lowest cost refit it, ``iterations`` times; the
    first action of the final mean is executed. Each step starts from the previous plan shifted by one.
    ``init_std`` and ``min_std`` are fractions of each axis' largest step (the data policy's max_step).
    ``population_decay`` (iCEM's gamma, Pinneri et al. 2020): iteration i draws candidates / decay**i of them,
    never fewer than twice the elites; 1 draws the same number each iteration."""

    # action sequences drawn per iteration (the first; see population_decay)
    candidates: int = ranged(128, min=2, max=MAX_CANDIDATES)
    # the lowest-cost sequences the Gaussian is refitted to
    elites: int = ranged(16, min=1)
    # refits per step
    iterations: int = ranged(3, min=1, max=MAX_ITERATIONS)
    # steps each sequence looks ahead (0.1 s each)
    horizon: int = ranged(8, min=1, max=MAX_HORIZON)
    # the Gaussian's first standard deviation, a fraction of each axis' largest step
    init_std: float = ranged(0.5, gt=0)
    # the floor of the refitted standard deviation, a fraction of each axis' largest step
    min_std: float = ranged(0.05, min=0)
    # iCEM's gamma: iteration i draws candidates / decay**i (at least twice the elites)
    population_decay: float = ranged(1.0, min=1)

    def check(self):
        if self.elites > self.candidates:
            yield "elites", f"must be at most candidates ({self.candidates}), got {self.elites}"

    def population(self, iteration: int) -> int:
        """The candidates drawn at ``iteration`` (0 first)."""
        decayed = round(self.candidates / self.population_decay ** iteration)
        return min(self.candidates, max(decayed, 2 * self.elites))

    def evaluated(self) -> int:
        """The candidates rolled out per step, over every iteration."""
        return sum(self.population(i) for i in range(self.iterations))

    def describe(self) -> str:
        """The budget, as the reports name it."""
        if self.population_decay == 1:
            return f"{self.candidates} x {self.iterations} iterations, horizon {self.horizon}"
        drawn = " + ".join(str(self.population(i)) for i in range(self.iterations))
        return f"{drawn} candidates (decay {self.population_decay:g}), horizon {self.horizon}"


@dataclass
class TouchConfig:
    """Bring finger link ``link`` (0 base .. 19 tip) into contact with the chosen box and hold its force within
    ``target_force`` ± ``tolerance`` for ``hold_steps`` consecutive steps. The chosen box is the heaviest whose
    top lies at most ``max_box_top`` above the ground (the tip reaches 0.14 m at the arm's top height)."""

    # the finger link to bring onto the box: 0 at the base .. 19 the tip
    link: int = ranged(19, min=0, max=19)
    # N, the force the link is to hold on the box
    target_force: float = ranged(0.5, gt=0)
    # N, how far from target_force the held force may be
    tolerance: float = ranged(0.2, gt=0)
    # consecutive steps the force must stay in the band for a success (10: 1 s)
    hold_steps: int = ranged(10, min=1, max=MAX_STEPS)
    other_limit: float = ranged(0.5, gt=0)  # other links' force above this is penalised in the cost
    # m, the highest box top the chosen box may have (the heaviest such box is chosen)
    max_box_top: float = ranged(0.13, gt=0)
    contact_distance: float = ranged(0.002, min=0)  # the link counts as on the box within this distance
    # cost weight per cm of the link's distance to the box
    distance_weight: float = ranged(1.0, min=0)
    # per squared tolerance of the link's force error against target_force
    force_weight: float = ranged(1.0, min=0)
    # per squared tolerance of the other links' force above other_limit
    other_weight: float = ranged(1.0, min=0)
    action_weight: float = ranged(0.2, min=0)  # per squared action, each axis in units of its largest step
    # per step of the link predicted out of contact (1 - its contact probability), where the model has a contact head
    contact_weight: float = ranged(0.0, min=0)


@dataclass
class AvoidConfig:
    """Move the arm between two poses drawn per episode (each hangs the finger's tip ``goal_height`` above the
    ground, ``clearance`` clear of every box; at least ``min_steps`` steps apart on some axis) without any
    link's force exceeding ``force_limit``. The arm is placed at the first and settles; the second is reached
    when each of q1, q2, q3 is within ``tolerance`` of it."""

    # N, the force no finger link may exceed on the way
    force_limit: float = ranged(0.5, gt=0)
    # m, the range the tip's height above the ground is drawn from, at either pose (low, high)
    goal_height: tuple[float, float] = ranged((0.03, 0.08), min=0)
    # rad, m, m: how close to the goal pose each of q1, q2, q3 must come
    tolerance: tuple[float, float, float] = ranged((0.03, 0.01, 0.01), gt=0)
    # m, the least distance between the finger and every box at either pose
    clearance: float = ranged(0.03, min=0)
    min_steps: float = ranged(5.0, min=0)  # the poses' distance, each axis in units of its largest step
    # cost weight per step of distance to the goal (each axis in units of its largest step)
    goal_weight: float = ranged(1.0, min=0)
    # per squared 0.1 N of each link's force above margin x force_limit
    force_weight: float = ranged(1.0, min=0)
    action_weight: float = ranged(0.0, min=0)  # per squared action, each axis in units of its largest step
    # the fraction of force_limit above which the cost counts a link's force
    margin: float = ranged(0.5, min=0, max=1)
    # per link predicted in contact (the sum of the links' contact probabilities) and step, where the model has
    # a contact head
    contact_weight: float = ranged(0.0, min=0)
    # per link and step of predicted proximity to a box, (1 - d / proximity_margin)^2 for a predicted distance d
    # below the margin (m), where the model has a distance head (vtp.control.models.Outcome.distance)
    proximity_weight: float = ranged(0.0, min=0)
    # m, the predicted distance below which proximity_weight counts
    proximity_margin: float = ranged(0.01, gt=0)

    def check(self):
        if not self.goal_height[0] <= self.goal_height[1]:
            yield "goal_height", f"needs low <= high, got {self.goal_height}"


def _privileged_budget() -> PlannerConfig:
    return PlannerConfig(candidates=12, elites=3, iterations=2, horizon=5)


@dataclass
class ControlConfig:
    """A `vtp control` run: the task and its episodes, the controllers compared and the planners' budgets."""

    # the task run: touch or avoid (their sections below)
    task: Literal["touch", "avoid"] = "touch"
    # episodes each controller runs, the same ones for each
    episodes: int = ranged(50, min=1, max=MAX_EPISODES)
    # the data scene's seed for these episodes: one that no training set used (data/default has seed 0)
    seed: int = ranged(1, min=0, max=MAX_SEED)
    # steps (0.1 s each) after which an episode that has not succeeded fails
    max_steps: int = ranged(50, min=1, max=MAX_STEPS)
    scene: str = "configs/data/default.yaml"  # the data config whose `sim` section is the scene
    # the controllers compared: learned (the planner with the checkpoint's model), random,
    # reactive (hand-written rules on the true force) and privileged (the planner with the simulator as its model)
    controllers: list[str] = field(default_factory=lambda: list(CONTROLLERS))
    # the privileged planner is slow (the simulator as its model): it runs the first N episodes (None: all; 0:
    # none, the privileged controller left out)
    privileged_episodes: int | None = ranged(None, min=0, max=MAX_EPISODES)
    vision_feedback: Literal["hold", "warp"] = "hold"  # a vision model's frame in its rollouts (warp: by its flow)
    # the learned planner's model corrected by its last one-step force residual (offset-free MPC,
    # vtp.control.models.OffsetCorrected); offset_gain filters the residual (1: the last one alone)
    offset_correction: bool = False
    # with offset_correction, the filter on the residual: 1 uses the last residual alone
    offset_gain: float = ranged(1.0, gt=0, max=1)
    # for a model with a variance head (vtp fit ... --model.init_args.network.heads.variance_weight 1): the factor on
    # its predicted standard deviation of each link's force, under which the tasks score the expected cost
    # (vtp.control.tasks; 0: the cost of the mean alone)
    force_uncertainty: float = ranged(1.0, min=0, max=MAX_FORCE_UNCERTAINTY)
    touch: TouchConfig = field(default_factory=TouchConfig)
    avoid: AvoidConfig = field(default_factory=AvoidConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    privileged: PlannerConfig = field(default_factory=_privileged_budget)

    def __post_init__(self):
        if self.privileged_episodes == 0:  # none: the privileged planner is left out, as if not named
            self.controllers = [name for name in self.controllers if name != "privileged"]

    def check(self):
        for name in self.controllers:
            if name not in CONTROLLERS:
                yield "controllers", f"unknown controller {name!r}; known: {', '.join(CONTROLLERS)}"
        if not self.controllers and self.privileged_episodes == 0:  # __post_init__ left privileged out
            yield "privileged_episodes", "0 leaves out the privileged planner, and no other controller is named"
        if not self.controllers:
            yield "controllers", "name at least one controller"

    def episodes_for(self, controller: str) -> int:
        if controller == "privileged" and self.privileged_episodes is not None:
            return min(self.episodes, self.privileged_episodes)
        return self.episodes


def task_path(task: str) -> Path:
    """A task name (touch, avoid: configs/control/NAME.yaml) or a yaml path."""
    path = Path(task)
    if path.suffix in (".yaml", ".yml"):
        return path
    for folder in (Path("configs") / "control", CONFIG_DIR):
        if (folder / f"{task}.yaml").is_file():
            return folder / f"{task}.yaml"
    known = sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))
    raise ConfigError(f"unknown task {task!r}: neither a yaml file nor one of "
                      f"{', '.join(known) or 'configs/control/*.yaml'}")


def load_control_config(task: str, **overrides) -> ControlConfig:
    """The task's yaml (a name or a path) with top-level command-line ``overrides`` (None: not given)."""
    return load_config(ControlConfig, task_path(task), overrides)


def resolve(path: str) -> Path:
    """A path of a config relative to the working directory, or else to the repository."""
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p
    repo = CONFIG_DIR.parents[1] / p
    return repo if repo.exists() else p
