"""A robot's layout: what each of its samples holds, channel by channel, and the camera's size.

vtp learns from any robot whose samples hold proprioception and an action, and any of a camera image, its
optical flow and contact forces. The [`Layout`][vtp.core.layout.Layout] says how many channels each has, their
names and units, which proprioceptive channels the action commands, and how the readings change in the robot's
mirror image (where it has one); and where the robot declares one, the range a channel's values keep to (a touch
sensor's force >= 0), which the model's predictions are kept in. ``dataset.json`` records it under ``modalities``
([`Layout.to_json`][vtp.core.layout.Layout.to_json]); the data module, the model, the baselines, the analyses,
the Predictor and the export read the sizes from it, and a checkpoint keeps the layout it was trained on
(PerceptionModule's ``layout``).

Units are SI: rad and m for joints (rad/s and m/s for rates), N for forces (N*m for torques), pixels for flow.
[`to_si`][vtp.core.layout.to_si] converts the common others (deg, mm, mN, ...) where data are imported.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from vtp.core.modalities import IMAGE, SPECS, VECTOR, ModalitySpec, vector_specs

# the units a layout's channels may have (SI), and the factor that takes each other known unit to one of them
# ("N*m": a torque, as a force-torque sensor reads it)
SI_UNITS = ("rad", "m", "N", "rad/s", "m/s", "N*m", "1")
TO_SI = {
    "deg": ("rad", np.pi / 180), "mrad": ("rad", 1e-3),
    "mm": ("m", 1e-3), "cm": ("m", 1e-2),
    "mN": ("N", 1e-3), "kN": ("N", 1e3),
    "deg/s": ("rad/s", np.pi / 180), "mm/s": ("m/s", 1e-3),
}


# what a channel of each unit measures: the word in the name of a modality's unit group ("proprio angle (rad)")
UNIT_WORDS = {"rad": "angle", "m": "position", "rad/s": "rate", "m/s": "speed", "N": "force", "N*m": "torque"}


def unit_suffix(unit: str) -> str:
    """The unit as the last part of a metric's name: ``rad`` -> ``rad``, ``rad/s`` -> ``rad_s``, ``N*m`` -> ``Nm``,
    ``1`` -> ``unitless``."""
    return "unitless" if unit == "1" else unit.replace("/", "_").replace("*", "")


def unit_of_suffix(suffix: str) -> str | None:
    """The SI unit that a metric name's last part names ([`unit_suffix`][vtp.core.layout.unit_suffix] read back);
    None where it names none."""
    return next((unit for unit in SI_UNITS if unit_suffix(unit) == suffix), None)


def unit_group_name(modality: str, unit: str) -> str:
    """A unit group's name, for a table whose unit stands in a column or a heading of its own: ``proprio
    angle``, ``proprio rate``, ``proprio`` (a unit without a word), ``proprio (unitless)``."""
    if unit == "1":
        return f"{modality} (unitless)"
    word = UNIT_WORDS.get(unit)
    return f"{modality} {word}" if word else modality


def unit_group_label(modality: str, unit: str) -> str:
    """A unit group as people read it: ``proprio angle (rad)``, ``proprio rate (rad/s)``, ``proprio (unitless)``."""
    name = unit_group_name(modality, unit)
    return name if unit == "1" else f"{name} ({unit})"


@dataclass(frozen=True)
class UnitGroup:
    """The channels of one modality that share a unit: what one RMSE may pool.

    Attributes:
        modality: the modality (proprio, ...).
        unit: the channels' unit.
        channels: their indices in the modality's order.
    """

    modality: str
    unit: str
    channels: tuple[int, ...]

    @property
    def suffix(self) -> str:
        """The unit as the last part of a metric's name (``rmse_proprio_rad_s``)."""
        return unit_suffix(self.unit)

    @property
    def name(self) -> str:
        """The group's name without its unit (``proprio rate``)."""
        return unit_group_name(self.modality, self.unit)

    @property
    def label(self) -> str:
        """The group as people read it (``proprio rate (rad/s)``)."""
        return unit_group_label(self.modality, self.unit)


class LayoutError(ValueError):
    """A layout (or a dataset.json's ``modalities``) that cannot describe samples: one line saying what."""


def to_si(unit: str, where: str) -> tuple[str, float]:
    """The SI unit of ``unit`` and the factor that converts to it.

    Args:
        unit: an SI unit (rad, m, N, rad/s, m/s, 1) or one vtp converts (deg, mrad, mm, cm, mN, kN, deg/s, mm/s).
        where: what the error line names (the mapping file and key).

    Returns:
        (SI unit, factor): values times the factor are in the SI unit.

    Raises:
        LayoutError: a unit vtp does not know, naming ``where``.
    """
    if unit in SI_UNITS:
        return unit, 1.0
    if unit in TO_SI:
        return TO_SI[unit]
    raise LayoutError(f"{where}: unknown unit {unit!r}; vtp takes {', '.join(SI_UNITS)} and converts "
                      f"{', '.join(TO_SI)}")


class Bounds(NamedTuple):
    """A modality's range, channel by channel, in each channel's unit (float32 [channels] each)."""

    low: np.ndarray  # each channel's least value, -inf where unbounded below
    high: np.ndarray  # each channel's greatest value, inf where unbounded above


@dataclass(frozen=True)
class Channels:
    """One vector modality's channels: their names and units, in order, and the range of values each may take
    where the robot declares one (a touch sensor's force >= 0).

    Attributes:
        names: each channel's name, none repeated.
        units: each channel's unit, as many as the names.
        low: each channel's least value (None: unbounded below), in its unit; None: no channel has one.
        high: each channel's greatest value (None: unbounded above), in its unit; None: no channel has one.
    """

    names: tuple[str, ...]
    units: tuple[str, ...]
    low: tuple[float | None, ...] | None = None
    high: tuple[float | None, ...] | None = None

    def __post_init__(self):
        if len(self.names) != len(self.units):
            raise LayoutError(f"{len(self.names)} channel names but {len(self.units)} units")
        if len(set(self.names)) != len(self.names):
            raise LayoutError(f"channel names repeat: {list(self.names)}")
        for name in ("low", "high"):
            bound = getattr(self, name)
            if bound is None:
                continue
            if len(bound) != len(self.names):
                raise LayoutError(f"{len(bound)} {name} bounds for {len(self.names)} channels {list(self.names)}")
            if bad := [b for b in bound if b is not None and (
                    isinstance(b, bool) or not isinstance(b, (int, float)) or not np.isfinite(b))]:
                raise LayoutError(f"{name} bound {bad[0]!r} is not a finite number (null: no bound)")
            declared = tuple(None if b is None else float(b) for b in bound)
            object.__setattr__(self, name, declared if any(b is not None for b in declared) else None)
        if self.low is not None and self.high is not None and (
                crossed := [n for n, lo, hi in zip(self.names, self.low, self.high)
                            if lo is not None and hi is not None and lo > hi]):
            raise LayoutError(f"channel {crossed[0]}'s low bound is above its high bound")

    def bounds(self) -> Bounds | None:
        """The range of each channel.

        Returns:
            Each channel's least and greatest value; None where no channel has a range.
        """
        if self.low is None and self.high is None:
            return None
        low = [-np.inf if b is None else b for b in (self.low or (None,) * len(self))]
        high = [np.inf if b is None else b for b in (self.high or (None,) * len(self))]
        return Bounds(np.array(low, np.float32), np.array(high, np.float32))

    def __len__(self) -> int:
        return len(self.names)

    @classmethod
    def named(cls, prefix: str, n: int, unit: str, low: float | None = None, high: float | None = None) -> Channels:
        """Channels named by number.

        Args:
            prefix: the names' start (``q``: ``q00``, ``q01``, ...).
            n: how many.
            unit: the unit of every one.
            low: every one's least value (a touch sensor's 0); None: unbounded below.
            high: every one's greatest value; None: unbounded above.

        Returns:
            ``n`` channels ``{prefix}00``, ``{prefix}01``, ... all of ``unit`` and of the range [low, high].
        """
        return cls(tuple(f"{prefix}{i:02d}" for i in range(n)), (unit,) * n, (low,) * n, (high,) * n)


@dataclass(frozen=True)
class Mirror:
    """The robot's mirror image: the sign of each proprio and action channel in it (images flip left to right,
    forces stay as they are; vtp.data.mirror)."""

    proprio: tuple[float, ...]
    action: tuple[float, ...]


@dataclass(frozen=True, init=False)
class Layout:
    """What one sample of a robot holds (see the module's docstring).

    Each vector modality (vtp.core.modalities: proprio and the action always, force and any registered one where
    the robot has it) maps to its [`Channels`][vtp.core.layout.Channels]; ``layout.proprio``, ``.action`` and
    ``.force`` read them.

    Args:
        proprio: the proprioceptive channels (joint angles and positions).
        action: the action's channels, a change of the commanded joints.
        force: the contact sensors' channels, one normal force each (N); None: the robot has none.
        image_size: the camera image's height and width in pixels (square, RGB); None: no camera.
        flow: whether samples hold the optical flow from t to t+1 (pixels, the image's size).
        commanded: the proprio channels the action commands, in the action's order (for velocity-free
            kinematics and the baselines); () where the action is not a change of proprio channels.
        mirror: the signs of the mirror image, or None where the robot and its scene have none.
        partner: whether samples split the force by partner (object_force.npy, next_object_force.npy) and hold
            each sensor's distance to the nearest object (object_distance.npy), as our simulator's do.
        robot: a name for people ("soft finger, 20 links").
        extra: what a dataset.json's ``modalities`` holds beyond these, kept as it is (ignored by comparisons).
        vectors: the channels of other vector modalities (a registered sensor's: ``{"wrench": Channels(...)}``).

    Raises:
        LayoutError: a layout that cannot describe samples (no proprio or action channel, units not SI, flow
            without a camera, a vector modality vtp does not know, ...), saying what.
    """

    channel_map: tuple[tuple[str, Channels], ...]  # vector modality -> its channels, in vector_specs' order
    image_size: int | None = None
    flow: bool = False
    commanded: tuple[int, ...] = ()
    mirror: Mirror | None = None
    partner: bool = False
    robot: str = ""
    extra: Mapping = field(default_factory=dict, compare=False)  # what a dataset.json adds, kept as it is

    def __init__(self, proprio: Channels | None = None, action: Channels | None = None, force: Channels | None = None,
                 image_size: int | None = None, flow: bool = False, commanded: Sequence[int] = (),
                 mirror: Mirror | None = None, partner: bool = False, robot: str = "", extra: Mapping | None = None,
                 vectors: Mapping[str, Channels | None] | None = None):
        given = dict(vectors or {})
        for name, channels in (("proprio", proprio), ("action", action), ("force", force)):
            if channels is not None or name not in given:
                given[name] = channels
        known = [s.name for s in vector_specs()]
        if unknown := sorted(set(k for k, v in given.items() if v is not None) - set(known)):
            raise LayoutError(f"unknown vector modalities {unknown}: vtp knows {known} (vtp.core.register_modality "
                              "adds one)")
        values = {"channel_map": tuple((k, given[k]) for k in known if given.get(k) is not None),
                  "image_size": image_size, "flow": flow, "commanded": tuple(commanded), "mirror": mirror,
                  "partner": partner, "robot": robot, "extra": dict(extra or {})}
        for name, value in values.items():
            object.__setattr__(self, name, value)
        self._check()

    def _check(self):
        for spec in vector_specs():
            if spec.required and not len(self.vectors.get(spec.name) or ()):
                raise LayoutError("a layout needs proprioception and an action, each with one channel or more")
        if self.image_size is not None and self.image_size < 8:
            raise LayoutError(f"image_size {self.image_size}: a camera image needs 8 pixels or more a side")
        if self.flow and self.image_size is None:
            raise LayoutError("flow is the camera image's: a layout with flow needs an image_size")
        if self.partner and self.force is None:
            raise LayoutError("partner forces split the contact force: a layout with partner needs force")
        if bad := [i for i in self.commanded if not 0 <= i < len(self.proprio)]:
            raise LayoutError(f"commanded channels {bad} are not proprio channels (0..{len(self.proprio) - 1})")
        if self.mirror is not None and (len(self.mirror.proprio), len(self.mirror.action)) != (
                len(self.proprio), len(self.action)):
            raise LayoutError(f"mirror signs for {len(self.mirror.proprio)} proprio and {len(self.mirror.action)} "
                              f"action channels; the layout has {len(self.proprio)} and {len(self.action)}")
        for name, ch in self.channel_map:
            if bad := sorted(set(ch.units) - set(SI_UNITS)):
                raise LayoutError(f"{name}'s units {bad} are not SI ({', '.join(SI_UNITS)})")
            if (unit := SPECS[name].required_unit) is not None and set(ch.units) != {unit}:
                raise LayoutError(f"{name} channels are normal forces in {unit}, got units {sorted(set(ch.units))}")

    def replace(self, **changes) -> Layout:
        """This layout with ``changes``: a robot's variant (without a partner split, without a sensor).

        Args:
            changes: constructor arguments (``partner=False``); a modality's name sets its channels
                (``force=None``: the robot has no force sensor).

        Returns:
            The new layout.
        """
        args = {"image_size": self.image_size, "flow": self.flow, "commanded": self.commanded, "mirror": self.mirror,
                "partner": self.partner, "robot": self.robot, "extra": self.extra, "vectors": dict(self.channel_map)}
        vectors = {**args.pop("vectors"), **{k: changes.pop(k) for k in list(changes) if k in SPECS}}
        return Layout(**{**args, **changes, "vectors": vectors})

    # --- the vector modalities' channels --------------------------------------------------------------------

    @property
    def vectors(self) -> dict[str, Channels]:
        """Each vector modality this robot's samples hold -> its channels."""
        return dict(self.channel_map)

    @property
    def proprio(self) -> Channels:
        """The proprioceptive channels."""
        return self.vectors["proprio"]

    @property
    def action(self) -> Channels:
        """The action's channels."""
        return self.vectors["action"]

    @property
    def force(self) -> Channels | None:
        """The contact sensors' channels; None: the robot has none."""
        return self.vectors.get("force")

    # --- sizes -------------------------------------------------------------------------------------------

    @property
    def dims(self) -> dict[str, int]:
        """Channels of each modality the model may take or predict: vectors by length, images by colour."""
        return {s.name: s.size(self) for s in SPECS.values()
                if s.held(self) and (s.input or s.output or s.required)}

    @property
    def modalities(self) -> tuple[str, ...]:
        """The modalities this robot's samples hold (velocity is derived from proprio)."""
        return tuple(self.dims)

    def channel_names(self, modality: str) -> list[str]:
        """The names of a modality's channels.

        Args:
            modality: a name of vtp.core.modalities.MODALITIES (proprio, velocity, force, vision, flow, ...).

        Returns:
            The names in order (velocity: proprio's; flow: dx, dy; vision: r, g, b); [] for a modality the
                layout lacks.
        """
        spec = SPECS.get(modality)
        return [] if spec is None or (spec.kind == VECTOR and not spec.held(self)) else spec.names(self)

    def units(self, modality: str) -> list[str]:
        """The unit of each of a modality's channels.

        Args:
            modality: a vector modality (proprio, velocity, action, force, ...).

        Returns:
            The units in channel order (velocity: proprio's, the change over one step); [] for an image modality
                or one the layout lacks.
        """
        spec = SPECS.get(modality)
        return [] if spec is None or not spec.held(self) else spec.units(self)

    def unit_groups(self, modality: str) -> tuple[UnitGroup, ...]:
        """A modality's channels grouped by unit, in the order each unit first appears.

        Args:
            modality: proprio, velocity, action or force.

        Returns:
            One [`UnitGroup`][vtp.core.layout.UnitGroup] per unit; () where [`units`][vtp.core.layout.Layout.units]
                gives none.
        """
        units = self.units(modality)
        return tuple(UnitGroup(modality, unit, tuple(i for i, u in enumerate(units) if u == unit))
                     for unit in dict.fromkeys(units))

    def bounds(self, modality: str) -> Bounds | None:
        """The range the layout declares for a modality's channels.

        Args:
            modality: a vector modality the layout names channels of (a predicted modality's range is what its
                outputs are kept in).

        Returns:
            Each channel's least and greatest value; None where the layout declares no range for the modality.
        """
        channels = self.vectors.get(modality)
        return None if channels is None else channels.bounds()

    def sample_keys(self) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
        """The files of one sample in the shards: the required modalities' files at t, then their files at t+1,
        then every other modality's, then the partner files and those of the modalities only partner data hold (the
        order dataset.json's ``keys`` lists them).

        Returns:
            File key (``proprio.npy``, ...) -> (dtype, shape).
        """
        specs = [s for s in SPECS.values() if s.held(self)]
        required, others = [s for s in specs if s.required], [s for s in specs if not s.required]
        keys = {}
        for spec in required:
            keys |= {k: v for k, v in spec.files(self).items() if k == spec.file}
        for spec in required:
            keys |= spec.files(self)
        partners = {f"{key}.npy" for spec in specs for key in spec.partners}
        for spec in others:
            if spec.needs != "partner":
                keys |= {k: v for k, v in spec.files(self).items() if k not in partners}
        for spec in specs:
            keys |= spec.files(self)
        return keys

    def describe(self) -> str:
        """One line for people: the robot and its sizes.

        Returns:
            E.g. "simulated soft finger, 20 links: proprio 23, action 3, force 20, camera 64x64, flow".
        """
        parts = [f"{name} {len(ch)}" for name, ch in self.channel_map]
        parts += [] if self.force is not None else ["no force"]
        parts += [f"camera {self.image_size}x{self.image_size}"] if self.image_size else ["no camera"]
        parts += ["flow"] if self.flow else []
        return (f"{self.robot}: " if self.robot else "") + ", ".join(parts)

    def differences(self, other: Layout, modalities: Sequence[str] | None = None) -> list[str]:
        """What differs between the two layouts' sizes.

        Args:
            other: the layout to compare with.
            modalities: the modalities a model uses; None: all of either's.

        Returns:
            One phrase per difference; empty where a model of these modalities fits both robots.
        """
        mine, theirs = self.dims, other.dims
        wanted = set(mine) | set(theirs) if modalities is None else {*modalities, "action"}
        wanted |= {SPECS[m].source for m in wanted if m in SPECS and SPECS[m].source}
        out = []
        for spec in [*vector_specs(), *(s for s in SPECS.values() if s.kind == IMAGE)]:
            m = spec.name
            if m in wanted and mine.get(m) != theirs.get(m):
                out.append(f"{m}: {mine.get(m, 'none')} against {theirs.get(m, 'none')} channels")
        if any(SPECS[m].kind == IMAGE for m in wanted if m in SPECS) and self.image_size != other.image_size:
            out.append(f"camera: {self.image_size} against {other.image_size} pixels")
        return out

    # --- dataset.json ------------------------------------------------------------------------------------

    def to_json(self) -> dict:
        """The layout as dataset.json's ``modalities`` and a checkpoint's ``layout`` hold it.

        Returns:
            A JSON-ready dict, which [`from_json`][vtp.core.layout.Layout.from_json] reads back.
        """
        def vector(ch: Channels) -> dict:
            bounds = {name: list(b) for name, b in (("low", ch.low), ("high", ch.high)) if b is not None}
            return {"shape": [len(ch)], "names": list(ch.names), "units": list(ch.units), **bounds}

        out = {"robot": self.robot, **{name: vector(ch) for name, ch in self.channel_map}}
        for spec in (s for s in SPECS.values() if s.kind == IMAGE and s.held(self)):
            out[json_name(spec)] = {"shape": list(spec.shape(self)), "units": spec.unit}
        out["commanded"] = list(self.commanded)
        out["mirror"] = None if self.mirror is None else {"proprio": list(self.mirror.proprio),
                                                          "action": list(self.mirror.action)}
        out["partner"] = self.partner
        return {**self.extra, **out}

    @classmethod
    def from_json(cls, data: Mapping, where: str = "layout") -> Layout:
        """Read the layout [`to_json`][vtp.core.layout.Layout.to_json] wrote.

        Args:
            data: dataset.json's ``modalities``, or a checkpoint's ``layout``.
            where: what the error line names (the file).

        Returns:
            The layout.

        Raises:
            LayoutError: data that are not a layout, naming ``where``.
        """
        try:
            def vector(name: str) -> Channels | None:
                entry = data.get(name)
                if entry is None:
                    return None
                low, high = (None if entry.get(b) is None else tuple(entry[b]) for b in ("low", "high"))
                return Channels(tuple(entry["names"]), tuple(entry["units"]), low, high)

            mirror = data.get("mirror")
            names = [s.name for s in vector_specs()]
            camera = json_name(SPECS["vision"])
            known = {"robot", *names, camera, "flow", "commanded", "mirror", "partner"}
            return cls(
                vectors={name: vector(name) for name in names},
                image_size=int(data[camera]["shape"][0]) if data.get(camera) else None,
                flow=bool(data.get("flow")), commanded=tuple(int(i) for i in data.get("commanded", ())),
                mirror=None if not mirror else Mirror(tuple(map(float, mirror["proprio"])),
                                                      tuple(map(float, mirror["action"]))),
                partner=bool(data.get("partner", False)), robot=str(data.get("robot", "")),
                extra={k: v for k, v in data.items() if k not in known},
            )
        except LayoutError as err:
            raise LayoutError(f"{where}: {err}") from None
        except (KeyError, TypeError, ValueError, IndexError, AttributeError) as err:
            raise LayoutError(f"{where}: not a layout ({type(err).__name__}: {err})") from None


def json_name(spec: ModalitySpec) -> str:
    """An image modality's entry in dataset.json's ``modalities``: its file's name (rgb, flow)."""
    return (spec.file or spec.next_file).removesuffix(".npy")


def generic_layout(proprio: int, action: int, force: int | None, image_size: int | None, flow: bool,
                   units: Mapping[str, Sequence[str] | str] | None = None) -> Layout:
    """A layout of these sizes with channels named by their modality (proprio00, ...), of ``units`` per modality
    (one unit for all channels, or one each; default rad, rad and N)."""
    units = dict(units or {})

    def channels(prefix: str, n: int, default: str) -> Channels:
        u = units.get(prefix, default)
        named = Channels.named(prefix, n, u if isinstance(u, str) else default)
        return named if isinstance(u, str) else Channels(named.names, tuple(u))

    return Layout(channels("proprio", proprio, "rad"), channels("action", action, "rad"),
                  channels("force", force, "N") if force else None, image_size, flow)
