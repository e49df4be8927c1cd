"""Strict loading of yaml into nested dataclasses: an unknown key or a bad value names itself.

Ranges are declared beside the fields, as metadata that ``from_dict`` checks::

    episodes: int = ranged(500, min=1)      # >= 1
    link_mass: float = ranged(0.02, gt=0)   # > 0 (every element, for a tuple)

``load_config`` names the file (or the command-line option) a bad value came from.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

from vtp.core.filenames import RUN_CONFIG

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration names an unknown key or holds an impossible value; ``key`` is its dotted path."""

    def __init__(self, message: str, key: str | None = None):
        super().__init__(message)
        self.key = key


LIMITS = {"min": ("at least", lambda v, b: v >= b), "gt": ("greater than", lambda v, b: v > b),
          "max": ("at most", lambda v, b: v <= b)}


def ranged(default: Any = dataclasses.MISSING, *, default_factory: Any = dataclasses.MISSING, **limits: float) -> Any:
    """A dataclass field whose value (each element, for a tuple or list) ``from_dict`` checks against
    ``limits``: ``min`` (>=), ``gt`` (>), ``max`` (<=)."""
    unknown = set(limits) - set(LIMITS)
    if unknown:
        raise TypeError(f"unknown limits {sorted(unknown)}; known: {list(LIMITS)}")
    return dataclasses.field(default=default, default_factory=default_factory, metadata=limits)


def _range_problem(value: Any, limits: dict) -> str | None:
    values = value if isinstance(value, (tuple, list)) else [value]
    for v in values:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            continue
        for name, bound in limits.items():
            words, ok = LIMITS[name]
            if not ok(v, bound):
                return f"must be {words} {bound}, got {v}"
    return None


def load_yaml(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file {path} not found")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError(f"{path}: not valid YAML{where} ({getattr(err, 'problem', None) or err})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return data


def read_run_config(run: str | Path) -> dict:
    """A fit's saved LightningCLI config (``RUN_CONFIG`` in its runs/NAME/version_N folder), as a dict."""
    path = Path(run) / RUN_CONFIG
    if not path.is_file():
        raise FileNotFoundError(f"{run} holds no {RUN_CONFIG}: not a `vtp fit` run folder (runs/NAME/version_N)")
    return load_yaml(path)


def from_dict(cls: type[T], data: dict, where: str = "") -> T:
    """Build dataclass ``cls`` from ``data``, recursing into dataclass-typed fields."""
    if not isinstance(data, dict):
        what = f"config key '{where.rstrip('.')}'" if where else "config"
        raise ConfigError(f"{what}: expected a mapping, got {data!r}", key=where.rstrip(".") or None)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    for key in data:
        if key not in fields:
            close = difflib.get_close_matches(key, fields, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else f"; known keys: {', '.join(fields)}"
            raise ConfigError(f"unknown config key '{where}{key}'{hint}", key=f"{where}{key}")
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        kind = hints[name]
        if dataclasses.is_dataclass(kind):
            kwargs[name] = from_dict(kind, value, f"{where}{name}.")
        else:
            kwargs[name] = _coerce(kind, value, f"{where}{name}")
    obj = cls(**kwargs)
    for f in fields.values():
        problem = _range_problem(getattr(obj, f.name), f.metadata) if f.metadata else None
        if problem:
            raise ConfigError(f"config key '{where}{f.name}': {problem}", key=f"{where}{f.name}")
    check = getattr(obj, "check", None)
    if check:
        for key, problem in check():
            raise ConfigError(f"config key '{where}{key}': {problem}", key=f"{where}{key}")
    return obj


def load_config(cls: type[T], path: str | Path | None, overrides: dict | None = None) -> T:
    """``cls`` from a yaml file (or its defaults) and top-level command-line ``overrides`` (None: not given).

    An error names the file, or the option, that the bad value came from.
    """
    data = load_yaml(path) if path else {}
    given = {k: v for k, v in (overrides or {}).items() if v is not None}
    data.update(given)
    try:
        return from_dict(cls, data)
    except ConfigError as err:
        top = (err.key or "").split(".")[0]
        origin = f"--{top} {given[top]}" if top in given else (str(path) if path else "")
        if not origin:
            raise
        raise ConfigError(f"{origin}: {err}", key=err.key) from None


def _coerce(kind: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(kind)
    if kind is float:
        number = value
        if isinstance(value, str):  # YAML 1.1 reads 1e-3 (no dot) and 1.0e+3 (sign) apart as strings
            try:
                number = float(value)
            except ValueError:
                number = None
        if isinstance(number, bool) or not isinstance(number, (int, float)):
            raise ConfigError(f"config key '{where}': expected a number, got {value!r}", key=where)
        if not math.isfinite(number):
            raise ConfigError(f"config key '{where}': expected a finite number, got {value!r}", key=where)
        return float(number)
    if kind in (int, str, bool):
        if type(value) is not kind:
            raise ConfigError(f"config key '{where}': expected {kind.__name__}, got {value!r}", key=where)
        return value
    if origin in (tuple, list):
        args = typing.get_args(kind)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"config key '{where}': expected a list, got {value!r}", key=where)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(f"config key '{where}': expected {len(args)} values, got {len(value)}", key=where)
            return tuple(_coerce(a, v, where) for a, v in zip(args, value))
        item = args[0] if args else Any
        return origin(_coerce(item, v, where) for v in value)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in typing.get_args(kind):
            return None
        return _coerce(next(a for a in typing.get_args(kind) if a is not type(None)), value, where)
    if origin is typing.Literal:
        if value not in typing.get_args(kind):
            raise ConfigError(f"config key '{where}': {value!r} is not one of {typing.get_args(kind)}", key=where)
        return value
    return value


def to_dict(obj: Any) -> dict:
    return dataclasses.asdict(obj)


def to_json_dict(obj: Any) -> dict:
    """A config as JSON holds it: tuples as lists (what a config written to a file reads back as)."""
    return json.loads(json.dumps(to_dict(obj)))
