"""The closed loop at 10 Hz: read, choose an action (timed), execute it for 0.1 s in the simulator, judge.

``run_episode`` plays one episode of one controller; ``run_task`` plays every controller of a config on the
same episodes (the data scene's episodes 0..N-1 of the config's seed) and gathers their records.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from tqdm.auto import tqdm

from vtp.control.config import ControlConfig
from vtp.control.controllers import PlannerController, RandomController, reactive_controller
from vtp.control.models import OPTIONAL_FIELDS, Ensemble, LearnedModel, OffsetCorrected, SimulatorModel
from vtp.control.planner import CEMPlanner
from vtp.control.scene import Reading, Scene
from vtp.control.tasks import make_task
from vtp.core.config import ConfigError


@dataclass
class EpisodeRun:
    record: dict  # JSON-ready: the outcome and the per-step traces
    readings: list[Reading] = field(default_factory=list)  # before each step, then the last (for diagnostics)
    actions: list[np.ndarray] = field(default_factory=list)


def run_episode(scene: Scene, task, controller, seed: int, episode: int, max_steps: int,
                progress: bool = True, recorder=None) -> EpisodeRun:
    """One episode; ``recorder`` (vtp.control.record.Recorder), where given, keeps its executed transitions."""
    goal, reading = task.start(seed, episode, scene.reset(seed, episode))
    controller.reset(seed, episode)
    if recorder is not None:
        recorder.begin(scene, seed, task.name, controller.name, episode, reading)
    run = EpisodeRun({}, [reading])
    values, oks, plan_ms, costs = [], [], [], []
    success_step = None
    label = f"{task.name} {controller.name} episode {episode}"
    with tqdm(total=max_steps, desc=label, unit="step", disable=not progress, leave=False) as bar:
        for t in range(max_steps):
            task.update()
            start = time.perf_counter()
            action = np.asarray(controller.act(reading), dtype=np.float64)
            plan_ms.append((time.perf_counter() - start) * 1e3)
            if hasattr(controller, "last"):
                costs.append(controller.last.get("cost"))
            executed = scene.clip(reading.command, action)
            reading = scene.step(action)
            run.readings.append(reading)
            run.actions.append(executed)
            if recorder is not None:
                recorder.step(executed, reading)
            judged = task.judge(reading, t)
            values.append(judged.value)
            oks.append(judged.ok)
            bar.update(1)
            bar.set_postfix(force=f"{judged.value:.2f} N")
            if judged.success:
                success_step = t + 1
            if judged.done:
                break
    dt = 1.0 / scene.cfg.log_hz
    run.record = {
        "episode": episode, "success": success_step is not None, "steps": len(values),
        "time_to_success_s": None if success_step is None else success_step * dt,
        "force_error": task.force_error(values), "goal": goal,
        "value": [round(v, 5) for v in values], "ok": oks, "plan_ms": [round(m, 3) for m in plan_ms],
        **({"plan_cost": costs} if costs else {}),
    }
    return run


def _predictors(predictor) -> list:
    """A predictor, several (an ensemble) or None, as a list."""
    return [] if predictor is None else list(predictor) if isinstance(predictor, (list, tuple)) else [predictor]


def learned_model(cfg: ControlConfig, predictor, reads):
    """The checkpoint's (or an ensemble's) rollouts, computing the optional Outcome fields in ``reads``."""
    members = [LearnedModel(p, cfg.vision_feedback, reads) for p in _predictors(predictor)]
    return members[0] if len(members) == 1 else Ensemble(members)


def has_distance_head(predictor) -> bool:
    cvaes = [p.graph.cvae for p in _predictors(predictor)]
    return bool(cvaes) and all(c.predicts_distance for c in cvaes)


def build_controllers(cfg: ControlConfig, scene: Scene, task, predictor) -> dict:
    """Each named controller of ``cfg``, in its order; the planners on the scene's arm limits. ``predictor``:
    the learned planner's model, or a list of several (an ensemble)."""
    out = {}
    limits = (scene.max_step, scene.low, scene.high)
    for name in cfg.controllers:
        if name == "learned":
            model = learned_model(cfg, predictor, task.reads)
            if cfg.offset_correction:
                model = OffsetCorrected(model, cfg.offset_gain)
            out[name] = PlannerController(name, CEMPlanner(cfg.planner, *limits), model, task)
        elif name == "privileged":
            out[name] = PlannerController(name, CEMPlanner(cfg.privileged, *limits), SimulatorModel(scene), task)
        elif name == "random":
            out[name] = RandomController(scene)
        else:
            out[name] = reactive_controller(task, scene)
    return out


def scene_config(cfg: ControlConfig, data_seeds=()):
    """The data scene (``cfg.scene``'s sim section); refuses a seed a training set used (the scene file's, or
    one of ``data_seeds``, the checkpoint's data's), and a scene of another finger than the default's (the
    tasks are written for it)."""
    from vtp.control.config import require_default_finger, resolve
    from vtp.data.config import load_data_config

    data = load_data_config(str(resolve(cfg.scene)))
    require_default_finger(data.sim.layout(), f"the scene {cfg.scene} holds")
    if cfg.seed in {data.seed, *data_seeds}:
        raise ConfigError(f"seed {cfg.seed} made training data ({cfg.scene} or the checkpoint's data): "
                          "control episodes must come from a seed no training set used (--seed)")
    return data.sim


def run_task(cfg: ControlConfig, predictor, data_seeds=(), progress: bool = True,
             diagnose: bool = True, recorder=None) -> dict:
    """Every controller of ``cfg`` on its episodes: {controller: [EpisodeRun]}, plus the learned model's (an
    ensemble's: its mean force)
    error along the executed trajectories (``diagnose``) under "diagnostics". ``data_seeds``: the seeds of the
    checkpoint's data (refused as the episodes' seed); ``recorder``: keeps every executed transition."""
    from vtp.control.diagnostics import rollout_error

    sim_cfg = scene_config(cfg, data_seeds)
    needs_rgb = any("vision" in p.graph.cvae.inputs for p in _predictors(predictor))
    learned = "learned" in cfg.controllers
    distances = learned and diagnose and has_distance_head(predictor)  # the diagnostics check the head
    scene = Scene(sim_cfg, render=needs_rgb and learned, distances=distances)
    try:
        task = make_task(cfg, scene)
        controllers = build_controllers(cfg, scene, task, predictor)
        runs: dict = {}
        for name, controller in controllers.items():
            runs[name] = [run_episode(scene, task, controller, cfg.seed, e, cfg.max_steps, progress,
                                       recorder)
                          for e in range(cfg.episodes_for(name))]
            if progress:
                done = runs[name]
                wins = sum(r.record["success"] for r in done)
                ms = np.mean([m for r in done for m in r.record["plan_ms"]])
                tqdm.write(f"{task.name} {name}: {wins}/{len(done)} succeeded, {ms:.1f} ms per step to choose")
        diagnostics = {}
        if diagnose and "learned" in controllers:  # the model along its own trajectories and the others'
            # the model itself (not its correction by the loop's readings), with every head it has
            model = learned_model(cfg, predictor, OPTIONAL_FIELDS if distances else OPTIONAL_FIELDS - {"distance"})
            diagnostics = {name: rollout_error(model, task, runs[name], cfg.planner.horizon)
                           for name in controllers if name != "random"}
        return {"runs": runs, "diagnostics": diagnostics, "task": task, "scene": sim_cfg}
    finally:
        scene.close()
