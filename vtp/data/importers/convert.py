"""One episode as a file holds it (``Raw``) into the arrays DatasetWriter takes, by a mapping.

The source keys of a modality are concatenated in the mapping's order and converted to SI; each observation
becomes its states before and after each transition (``proprio``, ``next_proprio``: T rows each), from T+1
rows or from T rows and the file's next state. A length that fits neither is refused naming the array where
the file holds it.
"""

from __future__ import annotations

import difflib
import json
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from vtp.data.importers.mapping import ImportMapping

AT_T = ("object_distance",)  # a state at t only: T rows (or T+1, the last unused), no next state


class ImportDataError(ValueError):
    """A file's episode that cannot be imported by its mapping: one line naming the file, episode and array."""


@dataclass
class Raw:
    """One episode of a file: its observations at t (T or T+1 rows), their next states where the file holds
    them, and what each transition holds (action, flow, meta), by source key. ``locate(key, kind)`` names an
    array where the file holds it (kind: "obs", "next" or "step"); ``held`` lists every key the episode holds
    of each kind ("obs", "step"), read or not, for the line that names a key it lacks; ``names`` the name of each
    channel of a key where the file gives them (LeRobot's features)."""

    name: str
    index: int
    now: dict[str, np.ndarray] = field(default_factory=dict)
    next: dict[str, np.ndarray] = field(default_factory=dict)
    per_step: dict[str, np.ndarray] = field(default_factory=dict)
    locate: Callable[[str, str], str] = lambda key, kind: key
    held: dict[str, list[str]] = field(default_factory=dict)
    names: dict[str, list[str]] = field(default_factory=dict)
    action_key: str = ""  # the action's source key, set by ``arrays``


def missing(raw: Raw, mapping: ImportMapping) -> list[tuple[str, str]]:
    """The declared arrays the episode lacks: (source key, kind) of each."""
    out = [(k, "obs") for keys in mapping.observations().values() for k in keys if k not in raw.now]
    return out + [(k, "step") for k in mapping.transitions().values() if k not in raw.per_step]


def nearest_held(raw: Raw, key: str, kind: str, shown: int = 6) -> str:
    """The keys of ``kind`` the episode holds, the nearest to ``key`` first: what a mistyped key was meant to be."""
    held = raw.held.get(kind, [])
    if not held:
        return f"it holds no {'observation' if kind == 'obs' else 'per-transition array'}"
    order = difflib.get_close_matches(key, held, n=len(held), cutoff=0)
    more = f", ... ({len(held)} in all)" if len(order) > shown else ""
    return f"it holds {', '.join(order[:shown])}{more} (nearest first)"


def _vector(x: np.ndarray) -> np.ndarray:
    return x.reshape(len(x), 1) if x.ndim == 1 else x


def widths(raw: Raw, mapping: ImportMapping) -> dict[str, int]:
    """The channels of each vector source key (proprio, action, force, partner): its last axis."""
    keys = [*mapping.proprio.keys, *(mapping.force.keys if mapping.force else []), *mapping.partner.values()]
    out = {}
    for k in keys:
        x = _vector(raw.now[k])
        if x.ndim != 2:
            raise ImportDataError(f"{raw.locate(k, 'obs')} has shape {raw.now[k].shape}: a vector per step, (T, "
                                  "channels)")
        out[k] = x.shape[1]
    action = _vector(raw.per_step[mapping.action.keys[0]])
    if action.ndim != 2:
        raise ImportDataError(f"{raw.locate(mapping.action.keys[0], 'step')} has shape {action.shape}: a vector per "
                              "transition, (T, channels)")
    return out | {mapping.action.keys[0]: action.shape[1]}


def _states(raw: Raw, key: str, steps: int, vector: bool) -> tuple[np.ndarray, np.ndarray]:
    """(states at t, at t+1) of ``key``, T rows each."""
    now = _vector(raw.now[key]) if vector else raw.now[key]
    if key in raw.next:
        nxt = _vector(raw.next[key]) if vector else raw.next[key]
        for x, kind in ((now, "obs"), (nxt, "next")):
            if len(x) != steps:
                raise ImportDataError(f"{raw.locate(key, kind)} has {len(x)} rows, and the episode {steps} transitions "
                                      f"({raw.locate(raw.action_key, 'step')}): with next states, both need {steps}")
        return now, nxt
    if len(now) != steps + 1:
        raise ImportDataError(f"{raw.locate(key, 'obs')} has {len(now)} rows, and the episode {steps} transitions "
                              f"({raw.locate(raw.action_key, 'step')}): observations need {steps + 1} (T+1), or "
                              f"{steps} with their next states ({raw.locate(key, 'next')})")
    return now[:-1], now[1:]


def _concatenated(raw: Raw, keys: list[str], steps: int, factor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pairs = [_states(raw, k, steps, vector=True) for k in keys]
    out = []
    for part in zip(*pairs):
        x = part[0] if len(part) == 1 else np.concatenate([np.asarray(p, np.float64) for p in part], axis=1)
        out.append(x if np.all(factor == 1) else np.asarray(x, np.float64) * factor)
    return out[0], out[1]


def _meta(raw: Raw, key: str, steps: int) -> list[dict]:
    lines = raw.per_step[key].reshape(-1)
    if len(lines) != steps:
        raise ImportDataError(f"{raw.locate(key, 'step')} has {len(lines)} entries for {steps} transitions")
    out = []
    for t, line in enumerate(lines):
        try:
            entry = json.loads(line.decode() if isinstance(line, bytes) else str(line))
        except (ValueError, UnicodeDecodeError):
            entry = None
        if not isinstance(entry, dict):
            raise ImportDataError(f"{raw.locate(key, 'step')}, step {t}: not a JSON object")
        out.append(entry)
    return out


def arrays(raw: Raw, mapping: ImportMapping, factors: dict[str, np.ndarray]) -> tuple[dict, list[dict] | None]:
    """The arrays of DatasetWriter.add_episode for ``raw`` (in SI), and its per-step meta where mapped."""
    action_key = mapping.action.keys[0]
    raw.action_key = action_key
    action = _vector(raw.per_step[action_key])
    steps = len(action)
    if steps < 1:
        raise ImportDataError(f"{raw.locate(action_key, 'step')} has no row: an episode needs a transition or more")
    out = {"action": action if np.all(factors["action"] == 1) else np.asarray(action, np.float64) * factors["action"]}
    for modality, keys in mapping.observations().items():
        if modality in AT_T:
            x = _vector(raw.now[keys[0]])
            if len(x) not in (steps, steps + 1):
                raise ImportDataError(f"{raw.locate(keys[0], 'obs')} has {len(x)} rows for {steps} transitions: it "
                                      f"needs {steps} (a state at t)")
            out[modality] = x[:steps]
        elif modality == "rgb":
            out["rgb"], out["next_rgb"] = _states(raw, keys[0], steps, vector=False)
        else:
            out[modality], out[f"next_{modality}"] = _concatenated(raw, keys, steps, factors[modality])
    if mapping.flow_mode == "given":
        out["flow"] = raw.per_step[mapping.flow]
    meta = _meta(raw, mapping.meta, steps) if mapping.meta is not None else None
    return out, meta


def sources(raw: Raw, mapping: ImportMapping, array: str | None) -> str:
    """Where the file holds the writer's ``array`` (proprio, next_force, flow, ...): for an error line."""
    if array is None:
        return ""
    base = array.removeprefix("next_")
    kind = "next" if array.startswith("next_") else "obs"
    if base in ("action", "flow"):
        return raw.locate(mapping.transitions()[base], "step")
    keys = mapping.observations().get(base, [])
    return ", ".join(raw.locate(k, kind if k in raw.next else "obs") for k in keys)
