"""`vtp sweep`: an Optuna study whose trials are `vtp fit` runs, defined by a yaml file under sweeps/.

The definition (see sweeps/paper_grid.yaml; every key but `study.name`, `space` and one config is optional)::

    study:
      name: paper_grid
      storage: null               # null: sqlite:///<out>/<name>.db; any RDB URL; journal:PATH or PATH.log
      directions: [minimize, minimize]          # or `direction: minimize`
      objectives: [test/rmse_proprio, test/rmse_force]   # or `objective: ...`; keys of test_metrics.json
                                  # or `<monitor>_best` (the checkpoint's best score, e.g. val/loss_best)
      sampler: {class_path: optuna.samplers.GridSampler, init_args: {seed: 0}}   # search_space comes from `space`
      pruner: null                # e.g. {class_path: optuna.pruners.MedianPruner, init_args: {...}}
      heartbeat: {interval: 30, grace_period: 120, max_retry: 2}   # RDB storages only; null: off
    out: sweeps_out/paper_grid    # the sweep's folder (default sweeps_out/<name>): trial_NNNN/, the .db
    n_trials: null                # the study's total (all workers together); null: a grid runs to exhaustion
    config: []                    # base LightningCLI config file(s), before the modality's
    modalities:                   # the NAMED choices of the `modality` parameter
      proprio: ../configs/proprio.yaml           # a config file (or list), or
      custom: {config: ../configs/vision_prop.yaml, inputs: [vision, proprio], outputs: [proprio, force]}
    fixed: {trainer.max_epochs: 20, data.init_args.root: data/small}   # dotted LightningCLI overrides
    space:                        # dotted LightningCLI keys (or `modality`) and their distributions
      modality: {type: categorical, choices: [proprio, vision_prop, vision_prop_flow]}
      model.init_args.latent_dim: {type: categorical, choices: [16, 64, 128]}   # a plain list is the same
      model.init_args.lr: {type: float, low: 1.0e-4, high: 3.0e-3, log: true}
      model.init_args.hidden_dim: {type: int, low: 64, high: 512, step: 64}
    pruning: {monitor: val/loss}  # what PyTorchLightningPruningCallback reports each validation epoch
    mi: {split: test, max_samples: 1000, force_summary: total, force: force, seed: 0}   # null: no MI
    torch_threads: null           # torch.set_num_threads for the trials (1: much faster on a busy 2-core CPU)

Paths: config files (`config`, `modalities`) are relative to the definition's folder (or absolute).
Values under `fixed` and `--set` go to LightningCLI unchanged, so a relative data root is relative to the
working directory, as for `vtp fit`. `out` and a relative storage path are relative to the working directory.

Each trial runs `vtp fit` through `vtp.lightning_cli.run_lightning` (the same code path) with
`--test_after_fit true`, its TensorBoard run, config.yaml and checkpoints in `<out>/trial_NNNN/`, and records
as user attributes: the test metrics (`test/rmse_<m>`, `test/baseline_rmse_<m>`, ...), the mutual information
of Table 1 (`mi_encoded`, `mi_conditioned`, `mi_gain_percent`), `modality`, `latent_dim`, `seed`, `run_dir`,
`checkpoint`, `duration_s`; a crash records `error` and the trial is FAILED, the sweep goes on.

Workers: any number of `vtp sweep` processes with the same definition and storage share the study. A grid
point is never run twice: GridSampler gives trial n the grid point n, and beyond that a trial whose point is
already done or running elsewhere is recorded FAILED with `duplicate_of` and not run. Restarting continues
the study: finished points are not redone; a trial stopped by Ctrl-C or SIGTERM is run again; a trial left
RUNNING by a killed process is failed and retried once its heartbeat is older than `grace_period` (RDB
storages), or at once with `--fail_running` (any storage: only when no other worker is alive);
`--retry_failed` runs crashed points again.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import itertools
import json
import math
import random
import shlex
import signal
import sys
import time
import traceback
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import optuna
import yaml
from lightning.pytorch.callbacks import Callback
from optuna.trial import TrialState

MODALITY = "modality"  # the space key whose choices are the names under `modalities`
CASES = {  # the paper's three modality cases, by (inputs, outputs)
    (frozenset({"proprio"}), frozenset({"proprio", "force"})): "proprio",
    (frozenset({"vision", "proprio"}), frozenset({"proprio", "force"})): "vision_prop",
    (frozenset({"vision", "proprio"}), frozenset({"proprio", "force", "flow"})): "vision_prop_flow",
}
TOP_KEYS = {"study", "out", "n_trials", "config", "modalities", "fixed", "space", "pruning", "mi", "torch_threads"}
STUDY_KEYS = {"name", "storage", "direction", "directions", "objective", "objectives", "sampler", "pruner", "heartbeat"}
MI_DEFAULTS = {"split": "test", "max_samples": 1000, "force_summary": "total", "force": "force", "seed": 0}
HEARTBEAT_DEFAULTS = {"interval": 30, "grace_period": 120, "max_retry": 2}
LIVE = (TrialState.COMPLETE, TrialState.PRUNED, TrialState.RUNNING, TrialState.FAIL)


class SweepError(ValueError):
    """A sweep definition or command line that cannot run."""


class DuplicateTrial(RuntimeError):
    """This trial's grid point is done or running in another trial: it is recorded FAILED and not run."""


def case_name(inputs, outputs) -> str:
    """`proprio`, `vision_prop`, `vision_prop_flow` for the paper's cases, else `in1+in2->out1+out2`."""
    name = CASES.get((frozenset(inputs), frozenset(outputs)))
    return name or f"{'+'.join(inputs)}->{'+'.join(outputs)}"


# ----------------------------------------------------------------------------------------- definition


@dataclass
class Sweep:
    name: str
    storage: str
    directions: list[str]
    objectives: list[str]
    sampler: dict | None
    pruner: dict | None
    heartbeat: dict | None
    out: Path
    n_trials: int | None
    configs: list[Path]
    modalities: dict[str, dict]  # name -> {"configs": [Path], "overrides": {dotted key: value}}
    fixed: dict[str, Any]
    space: dict[str, dict]  # dotted key -> {"type": ..., ...}, in the file's order
    monitor: str
    mi: dict | None
    torch_threads: int | None = None
    source: Path | None = None
    raw: dict = field(default_factory=dict)

    @property
    def grid(self) -> list[tuple] | None:
        """All points of an all-categorical space (tuples in `space` order), when the sampler is a grid."""
        if not self.is_grid:
            return None
        return list(itertools.product(*(spec["choices"] for spec in self.space.values())))

    @property
    def is_grid(self) -> bool:
        cls = None if self.sampler is None else _import(self.sampler["class_path"])
        return isinstance(cls, type) and issubclass(cls, optuna.samplers.GridSampler)

    def point(self, params: dict) -> tuple | None:
        return tuple(params[k] for k in self.space) if all(k in params for k in self.space) else None


def _as_list(value) -> list:
    return [] if value is None else list(value) if isinstance(value, (list, tuple)) else [value]


def _resolve(path: str, folder: Path) -> Path:
    p = Path(path).expanduser()
    p = p if p.is_absolute() else folder / p
    if not p.is_file():
        raise SweepError(f"config file {p} not found (config paths are relative to the sweep file's folder {folder})")
    return p.resolve()


def _check_space(space: dict) -> dict[str, dict]:
    if not isinstance(space, dict) or not space:
        raise SweepError("`space` must map dotted config keys to distributions")
    out = {}
    for key, spec in space.items():
        spec = {"type": "categorical", "choices": spec} if isinstance(spec, list) else dict(spec or {})
        kind = spec.get("type")
        if kind == "categorical":
            if not spec.get("choices"):
                raise SweepError(f"space.{key}: categorical needs a non-empty `choices` list")
            bad = [c for c in spec["choices"] if not (c is None or isinstance(c, (str, int, float, bool)))]
            if bad:
                raise SweepError(f"space.{key}: choices must be str, int, float, bool or null, got {bad} "
                                 "(name a modality subset and map it under `modalities` instead of a list)")
            unknown = set(spec) - {"type", "choices"}
        elif kind in ("float", "int"):
            if "low" not in spec or "high" not in spec:
                raise SweepError(f"space.{key}: {kind} needs `low` and `high`")
            if spec.get("log") and spec.get("step") not in (None, 1):
                raise SweepError(f"space.{key}: `log` and `step` exclude each other")
            unknown = set(spec) - {"type", "low", "high", "log", "step"}
        else:
            raise SweepError(f"space.{key}: type must be categorical, float or int, got {kind!r}")
        if unknown:
            raise SweepError(f"space.{key}: unknown keys {sorted(unknown)}")
        out[str(key)] = spec
    return out


# A definition names classes to build: only Optuna's (or our own) samplers and pruners, so that a sweep file
# cannot run arbitrary code (`class_path: subprocess.run` did) by naming any other callable.
CLASS_KINDS = {"sampler": ("samplers", "BaseSampler"), "pruner": ("pruners", "BasePruner")}
CLASS_PACKAGES = ("optuna.", "optuna_integration.", "vtp.")


def _check_class(spec, what: str) -> dict | None:
    if spec is None:
        return None
    if not isinstance(spec, dict) or "class_path" not in spec or set(spec) - {"class_path", "init_args"}:
        raise SweepError(f"study.{what} must be null or {{class_path: ..., init_args: {{...}}}}, got {spec!r}")
    class_path = str(spec["class_path"])
    module, base = CLASS_KINDS[what]
    base_class = getattr(getattr(optuna, module), base)
    if not class_path.startswith(CLASS_PACKAGES):
        raise SweepError(f"study.{what}.class_path {class_path!r}: a sweep may name only subclasses of "
                         f"optuna.{module}.{base} from {', '.join(p.rstrip('.') for p in CLASS_PACKAGES)}")
    cls = _import(class_path)
    if not (inspect.isclass(cls) and issubclass(cls, base_class)):
        raise SweepError(f"study.{what}.class_path {class_path!r} is not a subclass of optuna.{module}.{base}")
    return {"class_path": class_path, "init_args": dict(spec.get("init_args") or {})}


def load_sweep(path: str | Path | dict, sets: dict | None = None, storage: str | None = None,
               out: str | Path | None = None, n_trials: int | None = None) -> Sweep:
    """Read and check a sweep definition; ``sets`` (dotted key -> value) join `fixed`, the rest override."""
    if isinstance(path, dict):
        raw, folder, source = path, Path.cwd(), None
    else:
        source = Path(path)
        if not source.is_file():
            raise SweepError(f"sweep definition {source} not found")
        raw, folder = yaml.safe_load(source.read_text()) or {}, source.resolve().parent
    if unknown := set(raw) - TOP_KEYS:
        raise SweepError(f"unknown keys {sorted(unknown)} in the sweep definition; known: {sorted(TOP_KEYS)}")
    study = dict(raw.get("study") or {})
    if unknown := set(study) - STUDY_KEYS:
        raise SweepError(f"unknown keys {sorted(unknown)} under `study`; known: {sorted(STUDY_KEYS)}")
    if not study.get("name"):
        raise SweepError("`study.name` is required")
    name = str(study["name"])
    directions = _as_list(study.get("directions", study.get("direction", "minimize")))
    objectives = _as_list(study.get("objectives", study.get("objective", "test/rmse_force")))
    if len(directions) != len(objectives):
        raise SweepError(f"{len(objectives)} objective(s) {objectives} but {len(directions)} direction(s) {directions}")
    if bad := [d for d in directions if d not in ("minimize", "maximize")]:
        raise SweepError(f"directions must be minimize or maximize, got {bad}")
    space = _check_space(raw.get("space"))

    modalities = {}
    for mname, spec in (raw.get("modalities") or {}).items():
        spec = spec if isinstance(spec, dict) else {"config": spec}
        if unknown := set(spec) - {"config", "inputs", "outputs"}:
            raise SweepError(f"modalities.{mname}: unknown keys {sorted(unknown)} (config, inputs, outputs)")
        overrides = {f"model.init_args.{k}": list(spec[k]) for k in ("inputs", "outputs") if k in spec}
        modalities[str(mname)] = {"configs": [_resolve(c, folder) for c in _as_list(spec.get("config"))],
                                  "overrides": overrides}
    if MODALITY in space:
        if space[MODALITY]["type"] != "categorical":
            raise SweepError(f"space.{MODALITY} must be categorical over the names under `modalities`")
        if missing := [c for c in space[MODALITY]["choices"] if c not in modalities]:
            raise SweepError(f"space.{MODALITY} choices {missing} are not defined under `modalities` ({sorted(modalities)})")
    configs = [_resolve(c, folder) for c in _as_list(raw.get("config"))]
    if not configs and not (MODALITY in space and all(modalities[c]["configs"] for c in space[MODALITY]["choices"])):
        raise SweepError("no base config: give `config` or a `modality` in `space` whose `modalities` name config files")

    fixed = {str(k): v for k, v in (raw.get("fixed") or {}).items()}
    fixed.update(sets or {})
    if both := sorted(set(fixed) & set(space)):
        raise SweepError(f"keys both fixed and searched: {both}")

    sampler, pruner = _check_class(study.get("sampler"), "sampler"), _check_class(study.get("pruner"), "pruner")
    if pruner is not None and len(directions) > 1:
        raise SweepError("pruning is for single-objective studies only: drop `study.pruner` or use one objective")
    heartbeat = study.get("heartbeat", HEARTBEAT_DEFAULTS)
    heartbeat = None if heartbeat is None else {**HEARTBEAT_DEFAULTS, **heartbeat}
    mi = raw.get("mi", {})
    mi = None if mi is None else {**MI_DEFAULTS, **mi}
    out_dir = Path(out or raw.get("out") or Path("sweeps_out") / name).resolve()
    n = n_trials if n_trials is not None else raw.get("n_trials")
    sweep = Sweep(
        name=name, storage=storage or study.get("storage") or f"sqlite:///{out_dir / (name + '.db')}",
        directions=directions, objectives=objectives, sampler=sampler, pruner=pruner, heartbeat=heartbeat,
        out=out_dir, n_trials=None if n is None else int(n), configs=configs, modalities=modalities, fixed=fixed,
        space=space, monitor=str((raw.get("pruning") or {}).get("monitor", "val/loss")), mi=mi,
        torch_threads=None if raw.get("torch_threads") is None else int(raw["torch_threads"]), source=source, raw=raw,
    )
    if sweep.is_grid and any(s["type"] != "categorical" for s in space.values()):
        raise SweepError("a GridSampler needs a categorical (list) space for every key")
    if not sweep.is_grid and sweep.n_trials is None:
        raise SweepError("give `n_trials` (the study's total) for a sampler other than GridSampler")
    return sweep


def _import(class_path: str):
    module, _, name = class_path.rpartition(".")
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError, ValueError) as err:
        raise SweepError(f"cannot import {class_path!r}: {err}") from err


def instantiate(spec: dict | None, **fill):
    """``class_path(**init_args)``; keys of ``fill`` the class takes and init_args lacks are added."""
    if spec is None:
        return None
    cls = _import(spec["class_path"])
    kwargs = dict(spec.get("init_args") or {})
    params = inspect.signature(cls).parameters
    kwargs.update({k: v for k, v in fill.items() if k in params and k not in kwargs})
    return cls(**kwargs)


# ----------------------------------------------------------------------------------------- storage


def open_storage(url: str, heartbeat: dict | None = None) -> optuna.storages.BaseStorage:
    """An RDB URL (sqlite:///..., postgresql://...), a `.db`/`.sqlite` path, or `journal:PATH` / `PATH.log`."""
    url = str(url)
    if url.startswith("journal:") or (url.endswith(".log") and "://" not in url):
        path = Path(url.removeprefix("journal:")).expanduser().resolve()
        path.parent.mkdir(parents=True, exist_ok=True)
        return optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(path)))
    if "://" not in url:
        url = f"sqlite:///{Path(url).expanduser().resolve()}"
    kwargs: dict[str, Any] = {}
    if url.startswith("sqlite:///"):
        Path(url.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
        kwargs["engine_kwargs"] = {"connect_args": {"timeout": 60}}  # several workers: wait for the lock
    with warnings.catch_warnings():  # heartbeats are "experimental" since optuna 2.9
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        if heartbeat:
            retry = optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=heartbeat["max_retry"])
            kwargs.update(heartbeat_interval=int(heartbeat["interval"]), grace_period=int(heartbeat["grace_period"]),
                          heartbeat_stale_trial_callback=retry)
        for attempt in range(5):  # workers starting together race to create the schema: the loser retries
            try:
                return optuna.storages.RDBStorage(url, **kwargs)
            except Exception as err:  # sqlalchemy IntegrityError / OperationalError (table exists, locked)
                if attempt == 4 or "sqlalchemy" not in type(err).__module__:
                    raise
                time.sleep(0.5 + random.random())
        raise AssertionError("unreachable")


def fail_stale(study: optuna.Study) -> None:
    """Fail (and, through the storage's callback, retry) RUNNING trials whose heartbeat is too old."""
    if optuna.storages._heartbeat.is_heartbeat_enabled(study._storage):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            optuna.storages.fail_stale_trials(study)


# ----------------------------------------------------------------------------------------- a trial


def cli_value(value) -> str:
    """A value as LightningCLI (jsonargparse, yaml) parses it back: 1e-05 becomes 1.0e-05, lists become json."""
    if isinstance(value, str):
        return value
    if isinstance(value, float):
        text = repr(value)
        return text.replace("e", ".0e") if "e" in text and "." not in text else text
    return json.dumps(value)


def fit_argv(sweep: Sweep, params: dict, trial_dir: Path) -> list[str]:
    """The `vtp fit` arguments of one trial: configs, fixed overrides, the trial's params, its folders."""
    modality = sweep.modalities.get(params.get(MODALITY)) if MODALITY in params else None
    argv = ["fit"]
    for config in sweep.configs + (modality["configs"] if modality else []):
        argv += ["--config", str(config)]
    overrides = {**sweep.fixed, **(modality["overrides"] if modality else {})}
    overrides.update({k: v for k, v in params.items() if k != MODALITY})
    for key, value in overrides.items():
        argv += [f"--{key}", cli_value(value)]
    return argv + [
        "--trainer.logger.init_args.save_dir", str(trial_dir.parent),
        "--trainer.logger.init_args.name", "null",
        "--trainer.logger.init_args.version", trial_dir.name,
        "--checkpoint.dirpath", str(trial_dir / "checkpoints"),
        "--test_after_fit", "true",
    ]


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
    """Table 1's cell pair for one checkpoint: MI(distance from centroid, force), encoded and conditioned."""
    from vtp.analysis.latent import mi_table
    from vtp.analysis.loading import load_datamodule, load_model, run_split

    model = load_model(ckpt_path)
    outputs = run_split(model, load_datamodule(ckpt_path, num_workers=0), split, max_samples)
    if force not in ("force", "next_force"):
        raise SweepError(f"mi.force must be force (at t) or next_force, got {force!r}")
    result = mi_table(outputs.encoded, outputs.conditioned, getattr(outputs, force), how=force_summary, seed=seed)
    return {**result, "split": split, "force": force}


def _finite(value):
    return float(value) if isinstance(value, (int, float)) and math.isfinite(value) else None


def find_duplicate(study: optuna.Study, trial: optuna.Trial, sweep: Sweep, params: dict) -> int | None:
    """The number of another trial that did or does run this grid point (COMPLETE, PRUNED, or RUNNING and older)."""
    grid_id = trial.study._storage.get_trial_system_attrs(trial._trial_id).get("grid_id")
    mine = sweep.point(params)
    for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED, TrialState.RUNNING)):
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
    from vtp.lightning_cli import run_lightning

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
        start, argv0 = time.monotonic(), sys.argv
        try:
            sys.argv = argv0[:1]  # LightningCLI warns when it sees both args and a command line
            cli = run_lightning(argv, callbacks=callbacks)
            attrs, values = collect(cli, sweep, params, history.epochs)
        except optuna.TrialPruned as err:
            trial.set_user_attr("pruned", str(err))
            raise
        except KeyboardInterrupt:
            trial.set_user_attr("interrupted", True)  # run again on restart
            raise
        except SystemExit as err:
            if isinstance(err.__context__, KeyboardInterrupt):  # Lightning turns Ctrl-C in fit into sys.exit(1)
                trial.set_user_attr("interrupted", True)
                raise KeyboardInterrupt("interrupted during fit") from err
            trial.set_user_attr("error", f"SystemExit({err.code}): LightningCLI rejected the arguments (see its message)")
            raise RuntimeError(f"LightningCLI exited with {err.code}: bad arguments? {shlex.join(argv)}") from err
        except Exception as err:
            trial.set_user_attr("error", f"{type(err).__name__}: {err}"[:4000])
            trial.set_user_attr("traceback", "".join(traceback.format_exc())[-4000:])
            raise
        finally:
            sys.argv = argv0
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
    trainer, hp = cli.trainer, cli.model.hparams
    log_dir = Path(trainer.log_dir)
    metrics = json.loads((log_dir / "test_metrics.json").read_text())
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
        raise SweepError(f"objective(s) {missing} not measured; available: {sorted(k for k in available if k.count('/') <= 1)}")
    values = [float(available[k]) for k in sweep.objectives]
    attrs: dict[str, Any] = {k: _finite(v) for k, v in available.items() if k.count("/") == 1 or k.endswith("_best")}
    if "best_epoch" in available:
        attrs["best_epoch"] = int(available["best_epoch"])
    attrs.update(
        modality=params.get(MODALITY) or case_name(hp.inputs, hp.outputs), case=case_name(hp.inputs, hp.outputs),
        inputs=list(hp.inputs), outputs=list(hp.outputs), latent_dim=int(hp.latent_dim),
        seed=cli.config[cli.subcommand].get("seed_everything"), checkpoint=str(best),
        last_checkpoint=last, config=str(log_dir / "config.yaml"),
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


# ----------------------------------------------------------------------------------------- the study


def counted(trials) -> list:
    """Trials that hold a grid point or a place in n_trials: all but WAITING ones and skipped duplicates."""
    return [t for t in trials if t.state in LIVE and t.user_attrs.get("duplicate_of") is None]


def remaining(study: optuna.Study, sweep: Sweep) -> tuple[int, str]:
    """How many trials may still start (WAITING ones included), and why none when 0."""
    trials = study.get_trials(deepcopy=False)
    waiting = sum(t.state == TrialState.WAITING for t in trials)
    live = counted(trials)
    free = math.inf
    if sweep.is_grid:
        taken = {p for t in live if (p := sweep.point(t.params)) is not None}
        starting = sum(t.state == TrialState.RUNNING and sweep.point(t.params) is None for t in live)
        free = len(set(sweep.grid) - taken) - starting
    if sweep.n_trials is not None:
        free = min(free, sweep.n_trials - len(live))
    left = waiting + max(0, int(free) if free != math.inf else 0)
    if left > 0:
        return left, ""
    running = [t.number for t in live if t.state == TrialState.RUNNING]
    what = f"grid of {len(sweep.grid)} points" if sweep.is_grid else f"n_trials={sweep.n_trials}"
    why = f"{what} done or taken"
    if running:
        why += (f"; trial(s) {running} still RUNNING (another worker, or one a killed process left: it is retried"
                " once its heartbeat is older than the grace period; or rerun with --fail_running if no worker is alive)")
    return 0, why


def requeue(study: optuna.Study, sweep: Sweep, trials, why: str) -> list[int]:
    """Enqueue the params of ``trials`` again unless another trial did, does or will run them."""
    others = [t for t in study.get_trials(deepcopy=False)
              if t.state in (TrialState.COMPLETE, TrialState.PRUNED, TrialState.RUNNING, TrialState.WAITING)]
    covered = [t.system_attrs.get("fixed_params") or t.params for t in others]
    queued = []
    for t in trials:
        if not t.params or t.params in covered:
            continue
        study.enqueue_trial(t.params, user_attrs={"retry_of": t.number, "retry_reason": why})
        covered.append(t.params)
        queued.append(t.number)
    return queued


def progress_line(study: optuna.Study, sweep: Sweep, trial) -> str:
    seconds = (trial.datetime_complete - trial.datetime_start).total_seconds() if trial.datetime_complete else math.nan
    if trial.state == TrialState.PRUNED and trial.intermediate_values:
        step = max(trial.intermediate_values)
        result = f"pruned at epoch {step}, {sweep.monitor}={trial.intermediate_values[step]:.5g}"
    else:
        result = f"{', '.join(sweep.objectives)}=" + (", ".join(f"{v:.5g}" for v in trial.values) if trial.values else "-")
    params = " ".join(f"{k.rsplit('.', 1)[-1]}={v}" for k, v in trial.params.items())
    done = sum(t.state == TrialState.COMPLETE for t in study.get_trials(deepcopy=False))
    total = len(sweep.grid) if sweep.is_grid else sweep.n_trials
    note = trial.user_attrs.get("error") or ""
    note = f"  ({note.splitlines()[0][:160]})" if note else ""
    return (f"[{sweep.name}] trial {trial.number:4d} {trial.state.name:8s} {seconds:7.1f}s  "
            f"{result}  {params}  [{done}/{total} complete]{note}")


def run_sweep(sweep: Sweep, retry_failed: bool = False, fail_running: bool = False) -> dict:
    """Create or continue the study and run trials until the grid or n_trials is done; counts by state."""
    import torch

    threads = torch.get_num_threads()
    if sweep.torch_threads is not None:
        torch.set_num_threads(sweep.torch_threads)
    try:
        return _run_sweep(sweep, retry_failed, fail_running)
    finally:
        torch.set_num_threads(threads)


def _run_sweep(sweep: Sweep, retry_failed: bool, fail_running: bool) -> dict:
    sweep.out.mkdir(parents=True, exist_ok=True)
    # our own progress line per trial instead of Optuna's warnings, whose tracebacks (a Ctrl-C's too) run to
    # a hundred lines; a crashed trial keeps its traceback in the user attribute `traceback`
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    storage = open_storage(sweep.storage, sweep.heartbeat)
    sampler = instantiate(sweep.sampler, search_space={k: s["choices"] for k, s in sweep.space.items()}
                          if sweep.is_grid else None)
    study = optuna.create_study(study_name=sweep.name, storage=storage, sampler=sampler,
                                pruner=instantiate(sweep.pruner), directions=sweep.directions, load_if_exists=True)
    study.set_user_attr("objectives", sweep.objectives)
    study.set_user_attr("fixed", {k: v if isinstance(v, (str, int, float, bool, type(None))) else str(v)
                                  for k, v in sweep.fixed.items()})
    study.set_user_attr("definition", str(sweep.source.resolve()) if sweep.source else None)
    print(f"[{sweep.name}] storage {sweep.storage}, folder {sweep.out}", flush=True)

    stuck: list[int] = []
    if fail_running:
        for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
            study._storage.set_trial_user_attr(t._trial_id, "error", "failed by --fail_running (left RUNNING)")
            study._storage.set_trial_state_values(t._trial_id, TrialState.FAIL)
            stuck.append(t.number)
        if stuck:
            print(f"[{sweep.name}] marked RUNNING trial(s) {stuck} FAILED (--fail_running)", flush=True)
    fail_stale(study)
    failed = [t for t in study.get_trials(deepcopy=False, states=(TrialState.FAIL,))
              if t.user_attrs.get("duplicate_of") is None
              and (retry_failed or t.number in stuck or t.user_attrs.get("interrupted"))]
    if queued := requeue(study, sweep, failed, "retry"):
        print(f"[{sweep.name}] running the points of trial(s) {queued} again", flush=True)

    mine: list[int] = []

    def after_trial(study: optuna.Study, trial) -> None:
        mine.append(trial.number)
        print(progress_line(study, sweep, trial), flush=True)
        fail_stale(study)
        if remaining(study, sweep)[0] == 0:
            study.stop()

    objective = make_objective(sweep)
    while True:
        left, why = remaining(study, sweep)
        if left == 0:
            print(f"[{sweep.name}] nothing left to run: {why}", flush=True)
            break
        n_before = len(study.get_trials(deepcopy=False))
        study.optimize(objective, catch=(Exception,), callbacks=[after_trial], gc_after_trial=True)
        if len(study.get_trials(deepcopy=False)) == n_before:  # nothing ran: do not spin
            break
    trials = study.get_trials(deepcopy=False)
    ran = [t for t in trials if t.number in mine]
    counts = {s.name: n for s in TrialState if (n := sum(t.state == s for t in trials))}
    by_state = {s.name: n for s in TrialState if (n := sum(t.state == s for t in ran))}
    print(f"[{sweep.name}] this worker ran {len(ran)} trial(s) {by_state}; the study holds {counts}", flush=True)
    return {"study": study, "ran": ran, "counts": counts}


# ----------------------------------------------------------------------------------------- the command


def _parse_set(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise SweepError(f"--set takes KEY=VALUE (a dotted LightningCLI key), got {item!r}")
        out[key.removeprefix("--")] = yaml.safe_load(value) if value else value
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vtp sweep", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="Definition format: see `python -c 'import vtp.sweep; help(vtp.sweep)'` "
                                       "or sweeps/paper_grid.yaml.")
    p.add_argument("--config", required=True, help="the sweep definition (sweeps/*.yaml)")
    p.add_argument("--n_trials", type=int, help="the study's total number of trials (all workers together)")
    p.add_argument("--storage", help="RDB URL, .db path, journal:PATH or PATH.log (default sqlite:///<out>/<name>.db)")
    p.add_argument("--out", help="the sweep's folder (default: the definition's `out`, or sweeps_out/<name>)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a fixed LightningCLI override, e.g. --set data.init_args.root=data/large (repeatable)")
    p.add_argument("--retry_failed", action="store_true", help="run the points of FAILED trials again")
    p.add_argument("--fail_running", action="store_true",
                   help="mark RUNNING trials FAILED and run them again: only when no other worker is alive")
    p.add_argument("--dry_run", action="store_true", help="print the trials' fit commands (grid) and exit")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        sweep = load_sweep(args.config, _parse_set(args.set), args.storage, args.out, args.n_trials)
    except SweepError as err:
        print(f"vtp sweep: {err}", file=sys.stderr)
        return 2
    if args.dry_run:
        points = sweep.grid or []
        for point in points:
            print("vtp " + shlex.join(fit_argv(sweep, dict(zip(sweep.space, point)), sweep.out / "trial_NNNN")))
        print(f"# {len(points)} grid point(s), run in the sampler's order (NNNN: the trial number); storage "
              f"{sweep.storage}" if points else "# not a grid: nothing to list")
        return 0
    previous = signal.signal(signal.SIGTERM, _raise_interrupt), signal.getsignal(signal.SIGINT)
    try:
        result = run_sweep(sweep, retry_failed=args.retry_failed, fail_running=args.fail_running)
    except KeyboardInterrupt:
        print(f"\n[{sweep.name}] interrupted: the trial in progress is FAILED (interrupted) and runs again when "
              "you rerun the same command", file=sys.stderr)
        return 130
    finally:  # Lightning ignores SIGINT after a Ctrl-C in fit: give the caller its handlers back
        signal.signal(signal.SIGTERM, previous[0])
        signal.signal(signal.SIGINT, previous[1])
    ran = result["ran"]
    ok = [t for t in ran if t.state in (TrialState.COMPLETE, TrialState.PRUNED) or t.user_attrs.get("duplicate_of") is not None]
    return 1 if ran and not ok else 0


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


if __name__ == "__main__":
    sys.exit(main())
