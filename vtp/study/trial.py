"""One trial of a sweep: its `vtp fit` command line, the objective that runs it, what it records."""

from __future__ import annotations

import contextlib
import json
import math
import shlex
import sys
import time
import traceback
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import optuna
from lightning.pytorch.callbacks import Callback
from optuna.trial import TrialState

from vtp.core.cases import case_name
from vtp.core.filenames import RUN_CONFIG, TEST_METRICS
from vtp.study.definition import MODALITY, Sweep, SweepError


class DuplicateTrial(RuntimeError):
    """This trial's grid point is done or running in another trial: it is recorded FAILED and not run."""


def cli_value(value) -> str:
    """A value as LightningCLI (jsonargparse, yaml) parses it back: 1e-05 becomes 1.0e-05, lists become json."""
    if isinstance(value, str):
        return value
    if isinstance(value, float):
        text = repr(value)
        return text.replace("e", ".0e") if "e" in text and "." not in text else text
    return json.dumps(value)


def fit_configs(sweep: Sweep, params: dict) -> list[Path]:
    """The config files of one trial's fit: the sweep's, then its modality's."""
    modality = sweep.modalities.get(params.get(MODALITY)) if MODALITY in params else None
    return sweep.configs + (modality["configs"] if modality else [])


def fit_overrides(sweep: Sweep, params: dict) -> dict[str, Any]:
    """The dotted LightningCLI overrides of one trial's fit, later ones over earlier ones: `fixed` (and
    `--set`), its modality's inputs and outputs, the trial's params."""
    modality = sweep.modalities.get(params.get(MODALITY)) if MODALITY in params else None
    overrides = {**sweep.fixed, **(modality["overrides"] if modality else {})}
    overrides.update({k: v for k, v in params.items() if k != MODALITY})
    return overrides


def fit_argv(sweep: Sweep, params: dict, trial_dir: Path) -> list[str]:
    """The `vtp fit` arguments of one trial: configs, fixed overrides, the trial's params, its folders."""
    return fit_command(fit_configs(sweep, params), fit_overrides(sweep, params), trial_dir)


def fit_command(configs: list[Path], overrides: dict[str, Any], trial_dir: Path) -> list[str]:
    """`vtp fit` arguments: ``configs``, then ``overrides``, then the trial folder's logger and checkpoints."""
    argv = ["fit"]
    for config in configs:
        argv += ["--config", str(config)]
    for key, value in overrides.items():
        argv += [f"--{key}", cli_value(value)]
    return argv + [
        "--trainer.logger.init_args.save_dir", str(trial_dir.parent),
        "--trainer.logger.init_args.name", "null",
        "--trainer.logger.init_args.version", trial_dir.name,
        "--checkpoint.dirpath", str(trial_dir / "checkpoints"),
        "--test_after_fit", "true",
    ]


@contextlib.contextmanager
def lone_argv() -> Iterator[None]:
    """sys.argv without this process's own arguments while LightningCLI parses a trial's: it warns when it
    sees both."""
    argv = sys.argv
    sys.argv = argv[:1]
    try:
        yield
    finally:
        sys.argv = argv


def suggest(trial: optuna.Trial, key: str, spec: dict):
    if spec["type"] == "categorical":
        return trial.suggest_categorical(key, spec["choices"])
    if spec["type"] == "float":
        return trial.suggest_float(key, float(spec["low"]), float(spec["high"]), log=bool(spec.get("log")),
                                   step=spec.get("step"))
    return trial.suggest_int(key, int(spec["low"]), int(spec["high"]), step=int(spec.get("step") or 1),
                             log=bool(spec.get("log")))


def latent_mi(ckpt_path: str | Path, split: str = "test", max_samples: int = 1000, force_summary: str = "total",
              force: str = "force", seed: int = 0) -> dict:
    """Table 1's cell pair for one checkpoint: ``vtp.analysis.loading.checkpoint_mi``, as `vtp analyze latent`."""
    from vtp.analysis.loading import check_mi_force, checkpoint_mi

    try:
        check_mi_force(force)
    except ValueError as err:
        raise SweepError(str(err)) from None
    return checkpoint_mi(ckpt_path, split, max_samples, force_summary, force, seed)


def _finite(value):
    return float(value) if isinstance(value, (int, float)) and math.isfinite(value) else None


def find_duplicate(study: optuna.Study, trial: optuna.Trial, sweep: Sweep, params: dict) -> int | None:
    """The number of another trial that did or does run this grid point (COMPLETE, PRUNED, or RUNNING and older)."""
    trials = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED, TrialState.RUNNING))
    grid_id = next((t.system_attrs.get("grid_id") for t in trials if t.number == trial.number), None)
    mine = sweep.point(params)
    for t in trials:
        if t.number == trial.number or t.user_attrs.get("duplicate_of") is not None:
            continue
        same = sweep.point(t.params) == mine if sweep.point(t.params) is not None else (
            grid_id is not None and t.system_attrs.get("grid_id") == grid_id)
        if same and (t.state != TrialState.RUNNING or t.number < trial.number):
            return t.number
    return None


class ValidationHistory(Callback):
    """Each epoch's val/* scalars: trainer.test() starts the callback metrics afresh, so keep them here."""

    def __init__(self):
        self.epochs: dict[int, dict[str, float]] = {}

    def on_validation_end(self, trainer, pl_module) -> None:
        if not trainer.sanity_checking:
            self.epochs[trainer.current_epoch] = {k: float(v) for k, v in trainer.callback_metrics.items()
                                                  if k.startswith("val/") and k.count("/") == 1 and v.numel() == 1}


def make_objective(sweep: Sweep):
    from vtp.training.lightning_cli import run_lightning

    def objective(trial: optuna.Trial):
        params = {key: suggest(trial, key, spec) for key, spec in sweep.space.items()}
        if sweep.is_grid and (other := find_duplicate(trial.study, trial, sweep, params)) is not None:
            trial.set_user_attr("duplicate_of", other)
            raise DuplicateTrial(f"grid point {params} is already taken by trial {other}: not run")
        trial_dir = sweep.out / f"trial_{trial.number:04d}"
        if trial_dir.exists() and any(trial_dir.iterdir()):  # a study deleted and started over in the same folder
            trial_dir.rename(trial_dir.with_name(f"{trial_dir.name}.stale-{time.strftime('%Y%m%d-%H%M%S')}"))
        argv = fit_argv(sweep, params, trial_dir)
        trial.set_user_attr("run_dir", str(trial_dir))
        trial.set_user_attr("command", "vtp " + shlex.join(argv))
        history = ValidationHistory()
        callbacks = [history]
        if len(sweep.directions) == 1 and sweep.pruner is not None:
            from optuna_integration import PyTorchLightningPruningCallback

            callbacks.append(PyTorchLightningPruningCallback(trial, monitor=sweep.monitor))
        start = time.monotonic()
        try:
            with lone_argv():
                cli = run_lightning(argv, callbacks=callbacks)
            attrs, values = collect(cli, sweep, params, history.epochs)
        except optuna.TrialPruned as err:
            trial.set_user_attr("pruned", str(err))
            raise
        except KeyboardInterrupt:  # Ctrl-C, in a fit too (run_lightning raises Interrupted, a KeyboardInterrupt)
            trial.set_user_attr("interrupted", True)  # run again on restart
            raise
        except Exception as err:
            trial.set_user_attr("error", f"{type(err).__name__}: {err}"[:4000])
            trial.set_user_attr("traceback", "".join(traceback.format_exc())[-4000:])
            raise
        finally:
            trial.set_user_attr("duration_s", round(time.monotonic() - start, 2))
        for key, value in attrs.items():
            trial.set_user_attr(key, value)
        return values[0] if len(values) == 1 else values

    return objective


def collect(cli, sweep: Sweep, params: dict, val_epochs: dict | None = None) -> tuple[dict, list[float]]:
    """A finished trial's user attributes and objective values, from its CLI, test_metrics.json and checkpoint.

    Objectives may be keys of test_metrics.json (the best checkpoint on the test split), `val/*` scalars at the
    best checkpoint's epoch, or `<monitor>_best` (the checkpoint's best score, e.g. `val/loss_best`).
    """
    trainer, hp = cli.trainer, cli.model.network
    log_dir = Path(trainer.log_dir)
    metrics = json.loads((log_dir / TEST_METRICS).read_text())
    ckpt = trainer.checkpoint_callback
    # test(ckpt_path="best") restored the callback's state as saved in the best checkpoint: last_model_path may lag
    last = Path(ckpt.dirpath) / f"{ckpt.CHECKPOINT_NAME_LAST}{ckpt.FILE_EXTENSION}" if ckpt and ckpt.dirpath else None
    last = str(last) if last is not None and last.is_file() else ""
    best = (ckpt.best_model_path or last) if ckpt else ""
    available = dict(metrics)
    if ckpt is not None and ckpt.monitor and ckpt.best_model_score is not None:
        available[f"{ckpt.monitor}_best"] = float(ckpt.best_model_score)
    scored = {e: m for e, m in (val_epochs or {}).items() if ckpt is not None and ckpt.monitor in m}
    if scored:  # the validation metrics of the epoch whose checkpoint was tested
        pick = min if ckpt.mode == "min" else max
        best_epoch = pick(scored, key=lambda e: scored[e][ckpt.monitor])
        available.update(scored[best_epoch])
        available["best_epoch"] = best_epoch
    if missing := [k for k in sweep.objectives if k not in available]:
        measured = sorted(k for k in available if k.count('/') <= 1)
        raise SweepError(f"objective(s) {missing} not measured; available: {measured}")
    values = [float(available[k]) for k in sweep.objectives]
    attrs: dict[str, Any] = {k: _finite(v) for k, v in available.items() if k.count("/") == 1 or k.endswith("_best")}
    if "best_epoch" in available:
        attrs["best_epoch"] = int(available["best_epoch"])
    attrs.update(
        modality=params.get(MODALITY) or case_name(hp.inputs, hp.outputs), case=case_name(hp.inputs, hp.outputs),
        inputs=list(hp.inputs), outputs=list(hp.outputs), latent_dim=int(hp.latent_dim),
        seed=cli.config[cli.subcommand].get("seed_everything"), checkpoint=str(best),
        last_checkpoint=last, config=str(log_dir / RUN_CONFIG),
        epochs=int(trainer.current_epoch),
    )
    if sweep.mi is not None and best:
        try:
            mi = latent_mi(best, **sweep.mi)
            attrs.update(mi_encoded=_finite(mi["mi_encoded"]), mi_conditioned=_finite(mi["mi_conditioned"]),
                         mi_gain_percent=_finite(mi["gain_percent"]), mi_n_samples=mi["n_samples"],
                         mi_force_summary=mi["force_summary"], mi_split=mi["split"], mi_force=mi["force"])
        except Exception as err:  # the RMSE stands without it
            attrs["mi_error"] = f"{type(err).__name__}: {err}"[:2000]
    return attrs, values
