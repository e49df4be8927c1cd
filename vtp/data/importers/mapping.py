"""The yaml mapping of `vtp data import`: which arrays of a file are which modality, in which units.

Every key is explained in docs/guides/own-robot.md; configs/import/ holds examples. A modality the mapping
does not declare is absent from the dataset (its layout has no force, no camera or no flow), as vtp treats a
missing sensor. Errors are one line naming the mapping file and the key
([`MappingError`][vtp.data.importers.mapping.MappingError]).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from vtp.core.config import ConfigError
from vtp.core.image_size import image_size_problem
from vtp.core.layout import Channels, Layout, LayoutError, Mirror, to_si
from vtp.core.modalities import vector_specs

TOP_KEYS = {"robot", "control_hz", "proprio", "action", "force", "image", "flow", "partner", "meta", "commanded",
            "mirror", "split", "split_fractions", "seed", "missing", "shard_size", "min_shards"}
VECTOR_KEYS = {"key", "keys", "units", "names", "low", "high"}
DEFAULT_UNITS = {"force": "N"}  # proprio's and the action's units are the mapping's to say


class MappingError(ConfigError):
    """A mapping that cannot say what the data are: one line naming the file and the key."""


@dataclass
class Vector:
    """A vector modality: its source keys (concatenated in order), their units, channel names and range (``low``,
    ``high``: one bound for every channel or one each, null for none, in the mapping's units) as given."""

    keys: list[str]
    units: str | list[str] | dict[str, str]
    names: list[str] | None = None
    low: float | list[float | None] | None = None
    high: float | list[float | None] | None = None

    def channels(self, widths: dict[str, int], where: str,
                 given: dict[str, list[str]] | None = None) -> tuple[Channels, np.ndarray]:
        """The SI channels of the concatenated keys of these ``widths``, and the factor of each to SI. Without
        the mapping's names, a key's channels are named as the file names them (``given``: key -> a name per
        channel, as LeRobot's info.json does), else KEY_0, KEY_1, ..."""
        total = sum(widths[k] for k in self.keys)
        if isinstance(self.units, str):
            units = [self.units] * total
        elif isinstance(self.units, dict):
            if missing := [k for k in self.keys if k not in self.units]:
                raise MappingError(f"{where}.units: no unit for key {missing[0]!r}")
            units = [self.units[k] for k in self.keys for _ in range(widths[k])]
        else:
            units = list(self.units)
        if len(units) != total:
            raise MappingError(f"{where}.units: {len(units)} units for {total} channels ({_widths(self.keys, widths)})")
        converted = [to_si(str(u), f"{where}.units") for u in units]
        names = self.names or [name for k in self.keys for name in _default_names(k, widths[k], given or {})]
        if len(names) != total:
            raise MappingError(f"{where}.names: {len(names)} names for {total} channels ({_widths(self.keys, widths)})")
        bounds = []
        for name, bound in (("low", self.low), ("high", self.high)):
            bound = bound if isinstance(bound, list) else [bound] * total
            if len(bound) != total:
                raise MappingError(f"{where}.{name}: {len(bound)} bounds for {total} channels "
                                   f"({_widths(self.keys, widths)}); one for all, or one per channel (null: none)")
            bounds.append(tuple(None if b is None else b * f for b, (_, f) in zip(bound, converted)))
        try:
            ch = Channels(tuple(map(str, names)), tuple(u for u, _ in converted), *bounds)
        except LayoutError as err:
            raise MappingError(f"{where}: {err}") from None
        return ch, np.array([f for _, f in converted])


def _default_names(key: str, width: int, given: dict[str, list[str]]) -> list[str]:
    """The names of a key's channels where the mapping gives none: the file's, else KEY (one), KEY_0, KEY_1, ..."""
    if len(given.get(key, ())) == width:
        return list(given[key])
    return [key] if width == 1 else [f"{key}_{i}" for i in range(width)]


def _widths(keys: list[str], widths: dict[str, int]) -> str:
    return ", ".join(f"{k}: {widths[k]}" for k in keys)


@dataclass
class ImportMapping:
    """A parsed mapping (docs/guides/own-robot.md), as [`load_mapping`][vtp.data.importers.mapping.load_mapping]
    reads it: each field is the mapping's key of that name, with its default where the file leaves it out;
    ``path`` is the file and ``content`` its yaml as read."""

    path: Path
    content: dict
    proprio: Vector
    action: Vector
    force: Vector | None = None
    image: str | None = None
    image_size: int | None = None  # None: the size the image encoder takes nearest to the source's
    flow: str | None = None  # "farneback", or the source key of a given flow; None: no flow
    partner: dict[str, str] = field(default_factory=dict)  # object_force, object_distance -> source key
    meta: str | None = None
    robot: str = ""
    control_hz: float | None = None
    # the proprio channel (name or index) each action channel drives, in the action's order, whether the action
    # sets its position (or a change of it), its velocity or its torque; [] (optional) where the action's channels
    # are not one joint each (an end effector's command)
    commanded: list = field(default_factory=list)
    mirror: dict | None = None
    split: str = "file"
    split_fractions: dict = field(default_factory=lambda: {"train": 0.8, "val": 0.1, "test": 0.1})
    seed: int = 0
    missing: str = "refuse"
    shard_size: int = 1000
    min_shards: int = 4

    @property
    def flow_mode(self) -> str:
        """Where the dataset's flow comes from: "none", "farneback" (computed from the images) or "given"."""
        return "none" if self.flow is None else "farneback" if self.flow == "farneback" else "given"

    def observations(self) -> dict[str, list[str]]:
        """The source keys of each state, read at t (and at t+1 where the file has them).

        Returns:
            Modality (proprio, force, rgb, object_force, object_distance) -> its source keys.
        """
        out = {"proprio": self.proprio.keys}
        if self.force is not None:
            out["force"] = self.force.keys
        if self.image is not None:
            out["rgb"] = [self.image]
        out.update({name: [key] for name, key in self.partner.items()})
        return out

    def transitions(self) -> dict[str, str]:
        """The source key of what each transition holds: the action, a given flow, the meta.

        Returns:
            Modality -> its source key.
        """
        out = {"action": self.action.keys[0]}
        if self.flow_mode == "given":
            out["flow"] = self.flow
        if self.meta is not None:
            out["meta"] = self.meta
        return out

    def layout(self, widths: dict[str, int],
               names: dict[str, list[str]] | None = None) -> tuple[Layout, dict[str, np.ndarray]]:
        """The dataset's layout for source keys of these widths.

        Args:
            widths: source key -> its channels, as the first episode holds them.
            names: source key -> the name of each of its channels, where the file gives them: the channels'
                names where the mapping gives none.

        Returns:
            (the layout, each vector modality's factors to SI).

        Raises:
            MappingError: a channel count, unit or name that does not fit, naming the file and key.
        """
        where = str(self.path)
        proprio, p_factor = self.proprio.channels(widths, f"{where}: proprio", names)
        action, a_factor = self.action.channels(widths, f"{where}: action", names)
        factors = {"proprio": p_factor, "action": a_factor}
        force = None
        if self.force is not None:
            force, factors["force"] = self.force.channels(widths, f"{where}: force", names)
            factors["object_force"] = factors["force"]
        commanded = []
        for c in self.commanded:
            if isinstance(c, str) and c not in proprio.names:
                raise MappingError(f"{where}: commanded: {c!r} is no proprio channel ({', '.join(proprio.names)})")
            commanded.append(proprio.names.index(c) if isinstance(c, str) else c)
        mirror = None
        if self.mirror is not None:
            mirror = Mirror(tuple(map(float, self.mirror["proprio"])), tuple(map(float, self.mirror["action"])))
        try:
            layout = Layout(proprio, action, force, self.image_size, self.flow is not None, tuple(commanded),
                            mirror, bool(self.partner), self.robot)
        except LayoutError as err:
            raise MappingError(f"{where}: {err}") from None
        return layout, factors


def _vector(value, name: str, where: str, one_key: bool = False) -> Vector:
    if isinstance(value, str):
        value = {"key": value}
    if not isinstance(value, Mapping):
        raise MappingError(f"{where}: {name}: a source key, or a mapping of key (or keys), units, names")
    if unknown := sorted(set(value) - VECTOR_KEYS):
        raise MappingError(f"{where}: {name}.{unknown[0]}: unknown key; {name} takes {', '.join(sorted(VECTOR_KEYS))}")
    if ("key" in value) == ("keys" in value):
        raise MappingError(f"{where}: {name}: give key (one array) or keys (arrays concatenated), one of them")
    keys = [value["key"]] if "key" in value else value["keys"]
    if not (isinstance(keys, list) and keys and all(isinstance(k, str) and k for k in keys)):
        raise MappingError(f"{where}: {name}.keys: a list of array names")
    if one_key and len(keys) > 1:
        raise MappingError(f"{where}: {name}: one key (the {name} array)")
    units = value.get("units", DEFAULT_UNITS.get(name))
    if units is None:
        raise MappingError(f"{where}: {name}.units: missing; the unit of every channel (e.g. rad, m, deg, mm), one "
                           "for all, a list of one per channel, or one per key")
    if not isinstance(units, (str, list, dict)):
        raise MappingError(f"{where}: {name}.units: a unit, a list of one per channel, or a mapping key -> unit")
    for unit in units if isinstance(units, list) else units.values() if isinstance(units, dict) else [units]:
        to_si(str(unit), f"{where}: {name}.units")
    names = value.get("names")
    if names is not None and not isinstance(names, list):
        raise MappingError(f"{where}: {name}.names: a list of one name per channel")
    for bound in ("low", "high"):
        given = value.get(bound)
        if given is not None and not all(b is None or (isinstance(b, (int, float)) and not isinstance(b, bool))
                                         for b in (given if isinstance(given, list) else [given])):
            raise MappingError(f"{where}: {name}.{bound}: a number (every channel's bound, in the mapping's units) "
                               "or a list of one per channel (null: none)")
    return Vector(list(keys), units, names, value.get("low"), value.get("high"))


def _choice(content: dict, key: str, choices: tuple[str, ...], where: str) -> str:
    value = content.get(key, choices[0])
    if value not in choices:
        raise MappingError(f"{where}: {key}: {value!r}, one of {', '.join(choices)}")
    return value


def _integer(content: dict, key: str, default: int, least: int, where: str) -> int:
    value = content.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or value < least:
        raise MappingError(f"{where}: {key}: an integer >= {least}, got {value!r}")
    return value


def load_mapping(path: str | Path) -> ImportMapping:
    """Read and check a mapping file (docs/guides/own-robot.md); reading it runs nothing (yaml.safe_load).

    Args:
        path: the mapping's yaml file.

    Returns:
        The parsed mapping.

    Raises:
        FileNotFoundError: no such file.
        MappingError: a file that is not yaml or a key that is unknown, missing or wrong, in one line naming
            the file and the key.
    """
    path = Path(path)
    where = str(path)
    try:
        content = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"mapping {path} not found") from None
    except (yaml.YAMLError, UnicodeDecodeError) as err:
        raise MappingError(f"{where}: not yaml ({' '.join(str(err).split())})") from None
    if not isinstance(content, dict):
        raise MappingError(f"{where}: a mapping of keys (proprio, action, ...), got {type(content).__name__}")
    if unknown := sorted(set(content) - TOP_KEYS):
        raise MappingError(f"{where}: {unknown[0]}: unknown key; a mapping takes {', '.join(sorted(TOP_KEYS))}")
    for required in (s.name for s in vector_specs() if s.required):
        if required not in content:
            raise MappingError(f"{where}: {required}: missing; every robot has proprioception and an action")
    m = ImportMapping(path, content, _vector(content["proprio"], "proprio", where),
                      _vector(content["action"], "action", where, one_key=True))
    if content.get("force") is not None:
        m.force = _vector(content["force"], "force", where)
    if (image := content.get("image")) is not None:
        image = {"key": image} if isinstance(image, str) else image
        if not isinstance(image, dict) or not isinstance(image.get("key"), str) or set(image) - {"key", "size"}:
            raise MappingError(f"{where}: image: the image's array name, or a mapping of key and size")
        m.image = image["key"]
        if image.get("size") is not None:
            m.image_size = _integer(image, "size", 0, 8, f"{where}: image")
            if (problem := image_size_problem(m.image_size)) is not None:
                raise MappingError(f"{where}: image.size: {problem}")
    if (flow := content.get("flow")) is not None:
        flow = flow.get("key") if isinstance(flow, dict) and set(flow) == {"key"} else flow
        if not isinstance(flow, str) or not flow:
            raise MappingError(f"{where}: flow: farneback (computed from the images), or the flow's array name")
        if m.image is None:
            raise MappingError(f"{where}: flow: the flow is the camera image's, and the mapping declares no image")
        m.flow = flow
    if (partner := content.get("partner")) is not None:
        if not isinstance(partner, dict) or set(partner) != {"object_force", "object_distance"}:
            raise MappingError(f"{where}: partner: a mapping of object_force and object_distance to array names")
        if m.force is None:
            raise MappingError(f"{where}: partner: the partner's force is part of the contact force: declare force")
        m.partner = {k: str(v) for k, v in partner.items()}
    m.meta = content.get("meta")
    m.robot = str(content.get("robot", ""))
    m.control_hz = content.get("control_hz")
    if m.control_hz is not None and (isinstance(m.control_hz, bool) or not isinstance(m.control_hz, (int, float))
                                     or m.control_hz <= 0):
        raise MappingError(f"{where}: control_hz: the rate of the actions, a positive number (Hz)")
    m.commanded = list(content.get("commanded") or [])
    if (mirror := content.get("mirror")) is not None:
        if not isinstance(mirror, dict) or set(mirror) != {"proprio", "action"}:
            raise MappingError(f"{where}: mirror: a mapping of proprio and action to one sign (1 or -1) per channel")
        m.mirror = mirror
    m.split = _choice(content, "split", ("file", "random"), where)
    m.missing = _choice(content, "missing", ("refuse", "skip"), where)
    m.split_fractions = content.get("split_fractions", m.split_fractions)
    fractions = m.split_fractions
    if not isinstance(fractions, dict) or set(fractions) != {"train", "val", "test"} or any(
            isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0 for v in fractions.values()) or abs(
            sum(fractions.values()) - 1) > 1e-6:
        raise MappingError(f"{where}: split_fractions: train, val and test, non-negative, summing to 1")
    m.seed = _integer(content, "seed", 0, 0, where)
    m.shard_size = _integer(content, "shard_size", 1000, 1, where)
    m.min_shards = _integer(content, "min_shards", 4, 1, where)
    return m
