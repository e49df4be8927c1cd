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
      model.init_args.network.latent_dim: {type: categorical, choices: [16, 64, 128]}   # a plain list is the same
      model.init_args.lr: {type: float, low: 1.0e-4, high: 3.0e-3, log: true}
      model.init_args.network.hidden_dim: {type: int, low: 64, high: 512, step: 64}
    pruning: {monitor: val/loss}  # what PyTorchLightningPruningCallback reports each validation epoch
    mi: {split: test, max_samples: 1000, force_summary: total, force: force, seed: 0}   # null: no MI
    torch_threads: null           # torch.set_num_threads for the trials (1: much faster on a busy 2-core CPU)

Paths: config files (`config`, `modalities`) are relative to the definition's folder (or absolute).
Values under `fixed` and `--set` go to LightningCLI unchanged, so a relative data root is relative to the
working directory, as for `vtp fit`; before any trial (and with `--dry_run`) `vtp fit`'s own parser reads each
modality's arguments, and a key it does not take is refused (vtp.study.fit_check). `out` and a relative storage
path are relative to the working directory.

Each trial runs `vtp fit` through `vtp.training.lightning_cli.run_lightning` (the same code path) with
`--test_after_fit true`, its TensorBoard run, config.yaml and checkpoints in `<out>/trial_NNNN/`, and records
as user attributes: the test metrics (`test/rmse_<m>`, `test/baseline_rmse_<m>`, ...), the mutual information
of Table 1 (`mi_encoded`, `mi_conditioned`, `mi_gain_percent`), `modality`, `latent_dim`, `seed`, `run_dir`,
`checkpoint`, `duration_s`; a crash records `error` and the trial is FAILED, the sweep goes on.

Workers: any number of `vtp sweep` processes with the same definition and storage share the study. A grid
point is never run twice: GridSampler gives trial n the n-th point of its shuffled grid
(`Sweep.grid`, what `--dry_run` lists), and beyond that a trial whose point is
already done or running elsewhere is recorded FAILED with `duplicate_of` and not run. Restarting continues
the study: finished points are not redone; a trial stopped by Ctrl-C or SIGTERM is run again; a trial left
RUNNING by a killed process is failed and retried once its heartbeat is older than `grace_period` (RDB
storages), or at once with `--fail_running` (any storage: only when no other worker is alive);
`--retry_failed` runs crashed points again.
"""

from __future__ import annotations

import importlib
import inspect
import itertools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import optuna

from vtp.core.config import ConfigError, load_yaml

MODALITY = "modality"  # the space key whose choices are the names under `modalities`
TOP_KEYS = {"study", "out", "n_trials", "config", "modalities", "fixed", "space", "pruning", "mi", "torch_threads"}
STUDY_KEYS = {"name", "storage", "direction", "directions", "objective", "objectives", "sampler", "pruner", "heartbeat"}
MI_DEFAULTS = {"split": "test", "max_samples": 1000, "force_summary": "total", "force": "force", "seed": 0}
HEARTBEAT_DEFAULTS = {"interval": 30, "grace_period": 120, "max_retry": 2}


class SweepError(ValueError):
    """A sweep definition or command line that cannot run."""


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
        """All points of an all-categorical space (tuples in `space` order), when the sampler is a grid, in the
        order the trials run them: optuna's GridSampler gives trial n the n-th point of its grid over the sorted
        parameter names, shuffled by numpy.random.RandomState(seed or 0), so not the file's order of the choices."""
        if not self.is_grid:
            return None
        names = sorted(self.space)
        points = list(itertools.product(*(self.space[k]["choices"] for k in names)))
        np.random.RandomState((self.sampler.get("init_args") or {}).get("seed") or 0).shuffle(points)
        return [tuple(point[names.index(k)] for k in self.space) for point in points]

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
    """Read and check a sweep definition; ``sets`` (dotted key -> value) join `fixed`, the rest override.

    The file is read as plain YAML (a python tag is refused, never run); a SweepError names the file."""
    if isinstance(path, dict):
        return _build(path, Path.cwd(), None, sets, storage, out, n_trials)
    source = Path(path)
    if not source.is_file():
        raise SweepError(f"sweep definition {source} not found")
    try:
        raw = load_yaml(source)
    except ConfigError as err:
        raise SweepError(f"{err}: write the definition as plain YAML (no python tags)") from None
    try:
        return _build(raw, source.resolve().parent, source, sets, storage, out, n_trials)
    except SweepError as err:
        raise SweepError(f"{source}: {err}") from None


def _mapping(section: dict, key: str) -> dict:
    """``section[key]`` as a dict (empty where absent or null); SweepError where it is something else."""
    value = section.get(key)
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise SweepError(f"`{key}` must be a mapping, got {value!r}")
    return dict(value)


def _count(value, what: str) -> int | None:
    """An optional whole number of the definition (null: none); SweepError where it is not one."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int):
        raise SweepError(f"`{what}` must be a whole number or null, got {value!r}")
    return value


def _build(raw: dict, folder: Path, source: Path | None, sets: dict | None, storage: str | None,
           out: str | Path | None, n_trials: int | None) -> Sweep:
    if unknown := set(raw) - TOP_KEYS:
        raise SweepError(f"unknown keys {sorted(unknown)} in the sweep definition; known: {sorted(TOP_KEYS)}")
    study = _mapping(raw, "study")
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
    for mname, spec in _mapping(raw, "modalities").items():
        spec = spec if isinstance(spec, dict) else {"config": spec}
        if unknown := set(spec) - {"config", "inputs", "outputs"}:
            raise SweepError(f"modalities.{mname}: unknown keys {sorted(unknown)} (config, inputs, outputs)")
        overrides = {f"model.init_args.network.{k}": list(spec[k]) for k in ("inputs", "outputs") if k in spec}
        modalities[str(mname)] = {"configs": [_resolve(c, folder) for c in _as_list(spec.get("config"))],
                                  "overrides": overrides}
    if MODALITY in space:
        if space[MODALITY]["type"] != "categorical":
            raise SweepError(f"space.{MODALITY} must be categorical over the names under `modalities`")
        if missing := [c for c in space[MODALITY]["choices"] if c not in modalities]:
            raise SweepError(f"space.{MODALITY} choices {missing} are not defined under `modalities` "
                             f"({sorted(modalities)})")
    configs = [_resolve(c, folder) for c in _as_list(raw.get("config"))]
    if not configs and not (MODALITY in space and all(modalities[c]["configs"] for c in space[MODALITY]["choices"])):
        raise SweepError("no base config: give `config` or a `modality` in `space` "
                         "whose `modalities` name config files")

    fixed = {str(k): v for k, v in _mapping(raw, "fixed").items()}
    fixed.update(sets or {})
    if both := sorted(set(fixed) & set(space)):
        raise SweepError(f"keys both fixed and searched: {both}")

    sampler, pruner = _check_class(study.get("sampler"), "sampler"), _check_class(study.get("pruner"), "pruner")
    if pruner is not None and len(directions) > 1:
        raise SweepError("pruning is for single-objective studies only: drop `study.pruner` or use one objective")
    heartbeat = None if "heartbeat" in study and study["heartbeat"] is None else {
        **HEARTBEAT_DEFAULTS, **_mapping(study, "heartbeat")}
    mi = None if "mi" in raw and raw["mi"] is None else {**MI_DEFAULTS, **_mapping(raw, "mi")}
    out_dir = Path(out or raw.get("out") or Path("sweeps_out") / name).resolve()
    n = n_trials if n_trials is not None else _count(raw.get("n_trials"), "n_trials")
    sweep = Sweep(
        name=name, storage=storage or study.get("storage") or f"sqlite:///{out_dir / (name + '.db')}",
        directions=directions, objectives=objectives, sampler=sampler, pruner=pruner, heartbeat=heartbeat,
        out=out_dir, n_trials=n, configs=configs, modalities=modalities, fixed=fixed,
        space=space, monitor=str(_mapping(raw, "pruning").get("monitor", "val/loss")), mi=mi,
        torch_threads=_count(raw.get("torch_threads"), "torch_threads"), source=source, raw=raw,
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
