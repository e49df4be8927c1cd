"""`vtp control`: model-predictive control in the data scene with a checkpoint, beside the baselines.

    vtp control --ckpt_path CKPT --task touch avoid [--episodes N] [--out runs/control]

For each task (configs/control/TASK.yaml, or a yaml path), every controller of the config plays the same
episodes; OUT/TASK/ receives results.json, report.md and force_over_time.png (vtp.control.report).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from vtp.cli.args import ArgumentParser, cpu_limit, integer, number, per_cpu_reason

DESCRIPTION = ("Closed-loop control at 10 Hz in the data scene: a CEM planner over the checkpoint's feedback "
               "rollouts, beside random actions, a reactive controller on the true force sensor and the same "
               "planner with the simulator as its model (privileged).")


def _parser() -> argparse.ArgumentParser:
    from vtp.control.config import MAX_EPISODES, MAX_FORCE_UNCERTAINTY, MAX_STEPS
    from vtp.data.config import MAX_SEED

    p = ArgumentParser(prog="vtp control", description=DESCRIPTION)
    p.add_argument("--ckpt_path", nargs="+",
                   help="a `vtp fit` checkpoint predicting proprio and force (needed by 'learned'); several: an "
                        "ensemble, the planner's cost averaged over them (PETS)")
    p.add_argument("--task", nargs="+", default=["touch"],
                   help="task names (configs/control/NAME.yaml: touch, avoid) or yaml paths (default: touch)")
    episodes = integer(min=1, max=MAX_EPISODES, why="each episode is played by every controller")
    p.add_argument("--episodes", type=episodes,
                   help=f"episodes per controller (the config's: 50), at most {MAX_EPISODES}")
    p.add_argument("--privileged_episodes", type=integer(min=0, max=MAX_EPISODES, why="the most --episodes takes"),
                   help="episodes of the privileged planner (the first N; 0: none, the privileged controller left "
                        f"out), at most {MAX_EPISODES}")
    p.add_argument("--max_steps", type=integer(min=1, max=MAX_STEPS, why="1000 s at 10 Hz"),
                   help=f"steps per episode at 10 Hz, at most {MAX_STEPS}")
    p.add_argument("--seed", type=integer(min=0, max=MAX_SEED, why="seeds are 32-bit"),
                   help=f"the data scene's seed to draw episodes from (not a training seed), at most {MAX_SEED}")
    p.add_argument("--controllers", help="comma-separated, of learned,random,reactive,privileged (the config's)")
    p.add_argument("--offset_correction", action="store_true", default=None,
                   help="correct the learned model by its last one-step force residual (offset-free MPC)")
    p.add_argument("--force_uncertainty",
                   type=number(min=0, max=MAX_FORCE_UNCERTAINTY, why="where the spread alone ranks the plans"),
                   help="for a checkpoint with a variance head: the factor on its predicted force spread, under "
                        f"which the tasks score the expected cost (0: the mean alone; the config's: 1), at most "
                        f"{MAX_FORCE_UNCERTAINTY:g}")
    p.add_argument("--out", default="runs/control", help="folder; each task writes OUT/TASK/ (default: %(default)s)")
    p.add_argument("--record", metavar="DIR",
                   help="write every executed transition to DIR as training shards (vtp.control.record), for "
                        "`vtp data merge`")
    p.add_argument("--threads", type=integer(min=1, max=cpu_limit(), why=per_cpu_reason()), default=1,
                   help=f"torch threads, at most {cpu_limit()} here (default: %(default)s, as timed)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def _data_seeds(checkpoint: dict) -> list[int]:
    """The seeds of the data the checkpoint was trained on, where its dataset.json is readable."""
    from vtp.data.integrity import read_manifest, training_seeds

    root = (checkpoint.get("datamodule_hyper_parameters") or {}).get("root")
    try:
        return training_seeds(read_manifest(root)) if root else []
    except Exception:  # the data folder moved or is gone: the scene file's seed is still checked
        return []


def run(a: argparse.Namespace) -> list[Path]:
    import torch

    from vtp.control.config import ControlError, load_control_config

    torch.set_num_threads(a.threads)
    controllers = a.controllers.split(",") if a.controllers else None
    configs = [(task, load_control_config(task, episodes=a.episodes, privileged_episodes=a.privileged_episodes,
                                          max_steps=a.max_steps, seed=a.seed, controllers=controllers,
                                          offset_correction=a.offset_correction,
                                          force_uncertainty=a.force_uncertainty))
               for task in a.task]
    predictor, data_seeds = None, []
    if any("learned" in cfg.controllers for _, cfg in configs):
        if not a.ckpt_path:
            raise ControlError("the 'learned' controller needs --ckpt_path (or leave it out with --controllers)")
        from vtp.control.config import require_default_finger
        from vtp.inference.loading import load_cvae
        from vtp.inference.predictor import Predictor
        from vtp.model.checkpoint import read_checkpoint

        predictor = []
        for path in a.ckpt_path:
            checkpoint = read_checkpoint(path)
            cvae = load_cvae(path, checkpoint)
            require_default_finger(cvae.layout, f"{path} was trained on")
            predictor.append(Predictor(cvae))
            data_seeds += _data_seeds(checkpoint)
    recorder = None
    if a.record:
        from vtp.control.record import Recorder

        recorder = Recorder(a.record, ckpt_path=_one_or_all(a.ckpt_path), tasks=[cfg.task for _, cfg in configs],
                            controllers=sorted({c for _, cfg in configs for c in cfg.controllers}))
    try:
        written = _run_tasks(a, configs, predictor, data_seeds, recorder)
    except BaseException:
        if recorder is not None:
            recorder.abort()
        raise
    if recorder is not None:
        recording = recorder.close()
        print(f"recorded {recording['samples']} samples of {len(recording['episodes'])} episodes in {a.record}: "
              f"`vtp data merge` adds them to a dataset's training split")
    return written


def _run_tasks(a, configs, predictor, data_seeds, recorder) -> list[Path]:
    from vtp.control.loop import run_task
    from vtp.control.report import write
    from vtp.core.config import to_json_dict

    written = []
    for task, cfg in configs:
        result = run_task(cfg, predictor, data_seeds, progress=not a.quiet, recorder=recorder)
        out = Path(a.out) / (cfg.task if task == cfg.task else Path(task).stem)
        meta = {
            "task": cfg.task, "description": result["task"].describe(cfg.max_steps), "seed": cfg.seed,
            "scene": cfg.scene, "ckpt_path": _one_or_all(a.ckpt_path), "config": to_json_dict(cfg),
            "budgets": {"learned": cfg.planner.describe() + _scoring(cfg, predictor),
                        "privileged": cfg.privileged.describe()},
        }
        records = {name: [r.record for r in runs] for name, runs in result["runs"].items()}
        results = write(out, result["task"], meta, records, result["diagnostics"])
        for name, s in results["summary"].items():
            print(f"{cfg.task} {name}: success {s['successes']}/{s['episodes']}, force error "
                  f"{s['force_error_N']:.3f} N, {s['plan_ms_mean']:.1f} ms per step")
        written.append(out)
    return written


def _one_or_all(paths: list[str] | None):
    """The checkpoint as results.json names it: its path, an ensemble's paths, or None."""
    return paths[0] if paths and len(paths) == 1 else paths


def _scoring(cfg, predictor) -> str:
    """How the learned planner scores a rollout, where it is not the mean's cost."""
    heads = [p.graph.cvae.variance_head is not None for p in predictor or []]
    if heads and all(heads) and cfg.force_uncertainty > 0:
        return f"; the expected cost, force spread x {cfg.force_uncertainty:g}"
    return ""


def main(argv: list[str]) -> int:
    import torch

    from vtp.control.config import ControlError
    from vtp.core.config import ConfigError
    from vtp.core.files import OutputError
    from vtp.model.checkpoint import CheckpointError

    a = _parser().parse_args(argv)
    threads = torch.get_num_threads()  # run() sets --threads; a caller in this process gets its own back
    try:
        for out in run(a):
            print(f"wrote {out}/results.json, report.md, force_over_time.png")
    except (ConfigError, CheckpointError, ControlError, OutputError) as err:
        print(f"vtp control: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("vtp control: interrupted", file=sys.stderr)
        return 130
    finally:
        torch.set_num_threads(threads)
    return 0
