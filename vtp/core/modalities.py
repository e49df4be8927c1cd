"""The one table of modalities and outputs: what each is called where, its unit, its channels, its statistics.

The CVAE, the data module, ``predict_step``, the prediction writer, ``vtp.Predictor`` and the export read
it, so that `vtp predict`'s npz keys, ``Predictor.predict``'s keys and the ONNX graph's output names are one
set (``output_names``).

- A *modality* (``MODALITIES``) is what the model takes or predicts: ``vision``, ``proprio``, ``velocity``,
  ``force``, ``flow``, and the ``action`` that conditions it.
- A *batch key* (``BATCH_KEYS``) is one tensor of a batch: the modality at t (``proprio``), its target at
  t+1 (``next_proprio``), and the training targets and partner keys beside them. Each names its file in a
  shard and the statistics that standardise it.
- An *output* is one prediction in physical units: a modality's (``next_proprio``), a head's
  (``HEAD_OUTPUTS``) or a latent (``LATENT_OUTPUTS``).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

from vtp.core.layout import Layout, UnitGroup

# Inputs are drawn from INPUT_MODALITIES, outputs from OUTPUT_MODALITIES. "vision" is the camera image at t
# (rgb.npy); "flow" the optical flow from t to t+1; "velocity" proprio_t - proprio_t-1, derived from the
# previous sample of the episode (vtp.data.velocity).
INPUT_MODALITIES = ("vision", "proprio", "velocity", "force")
OUTPUT_MODALITIES = ("proprio", "force", "flow")


@dataclass(frozen=True)
class Modality:
    """One modality: its unit, and its names as an input, a target and an output. Its channels (how many, their
    names and units) are the robot's: vtp.core.layout.Layout.channel_names and Layout.units."""

    name: str
    unit: str | None  # one unit of every robot's; None: each channel's own, as the robot's layout gives it
    target_key: str | None = None  # batch key of its target, the value at t+1 (outputs only)
    output_name: str | None = None  # the name of its prediction everywhere (outputs only)
    persistence_key: str | None = None  # batch key of its value at t, the persistence baseline's prediction
    argument: str | None = None  # its argument of vtp.Predictor, where not its name (its file in the shards)

    @property
    def argument_name(self) -> str:
        return self.argument or self.name


MODALITIES: dict[str, Modality] = {m.name: m for m in (
    Modality("vision", "RGB 0-255", argument="rgb"),
    Modality("proprio", None, "next_proprio", "next_proprio", persistence_key="proprio"),
    Modality("velocity", None),
    Modality("force", "N", "next_force", "next_force", persistence_key="force"),
    Modality("flow", "px", "flow", "flow"),
    Modality("action", None),
)}
# output modality -> the batch key holding its target (the state at t+1; flow is from t to t+1)
TARGET_KEYS = {name: MODALITIES[name].target_key for name in OUTPUT_MODALITIES}


class BatchKey(NamedTuple):
    """A batch key's file in the shards, the statistics that standardise it, and whether it is an image."""

    file: str
    stats: str
    image: bool = False


BATCH_KEYS: dict[str, BatchKey] = {
    "vision": BatchKey("rgb.npy", "vision", True),
    "next_vision": BatchKey("next_rgb.npy", "vision", True),
    "proprio": BatchKey("proprio.npy", "proprio"),
    "next_proprio": BatchKey("next_proprio.npy", "proprio"),
    "force": BatchKey("force.npy", "force"),
    "next_force": BatchKey("next_force.npy", "force"),
    "action": BatchKey("action.npy", "action"),
    "flow": BatchKey("flow.npy", "flow", True),
    # schema 2, the contact partner: the boxes' part of the force (N, force's statistics); the contact metrics
    # split by partner with them. object_distance: each link's distance to the nearest box at t (m, over its
    # clip), a training target only (the distance head)
    "object_force": BatchKey("object_force.npy", "force"),
    "next_object_force": BatchKey("next_object_force.npy", "force"),
    "object_distance": BatchKey("object_distance.npy", "distance"),
    # derived in memory (in_memory splits only) from object_distance.npy of the episode's next step: each link's
    # distance to the nearest box at t+1, NaN at an episode's last step (the next-distance head's target)
    "next_object_distance": BatchKey("object_distance.npy", "distance"),
    # derived from proprio.npy of this and the previous step (vtp.data.velocity)
    "velocity": BatchKey("proprio.npy", "velocity"),
}
# keys an output also takes where the dataset holds them (schema 2): the contact metrics by partner
PARTNER_KEYS = {"force": ["object_force", "next_object_force"]}
# keys derived from the same key of the episode's next step (vtp.data.memory.next_step_values): key -> source key
NEXT_STEP_KEYS = {"next_object_distance": "object_distance"}


class HeadOutput(NamedTuple):
    """A head's prediction: the output's name, its unit and what it is."""

    name: str
    unit: str
    meaning: str


# head (PerceptionCVAE's) -> its output, in the order the outputs list them
HEAD_OUTPUTS = {
    "contact": HeadOutput("next_contact", "probability", "each link's probability of contact at t+1"),
    "variance": HeadOutput("next_force_std", "N", "the standard deviation of each link's next-force error"),
    "next_distance": HeadOutput("next_object_distance", "m", "each link's distance to the nearest box at t+1"),
}
LATENT_OUTPUTS = ("encoded", "conditioned")


def output_names(outputs: Sequence[str], heads: Iterable[str] = ()) -> list[str]:
    """Every output of a model of output modalities ``outputs`` and heads ``heads``, in order: the modalities'
    predictions, the heads', then the two latents."""
    heads = set(heads)
    return ([MODALITIES[m].output_name for m in outputs] + [h.name for k, h in HEAD_OUTPUTS.items() if k in heads]
            + list(LATENT_OUTPUTS))


def keys_for(inputs: Sequence[str] | None, outputs: Sequence[str] | None, available: Iterable[str] | None = None,
             extra: Iterable[str] = ()) -> list[str]:
    """The batch keys a model of these modalities needs, and its ``extra`` ones (training targets beside the
    outputs); ``available``: the file names the dataset holds (dataset.json's ``keys``), which adds the
    partner keys of schema 2 where it has them. No modalities: every key the dataset holds (all but the
    partner keys where ``available`` is None)."""
    available = None if available is None else set(available)

    def held(key: str) -> bool:
        return available is not None and BATCH_KEYS[key].file in available

    if inputs is None or outputs is None:
        partner = {k for ks in PARTNER_KEYS.values() for k in ks}
        wanted = (lambda k: k not in partner) if available is None else held  # a robot may lack any sensor
        return [k for k in BATCH_KEYS if wanted(k) and k not in NEXT_STEP_KEYS]
    keys = {"action", *inputs}
    for m in outputs:
        keys.update(k for k in (MODALITIES[m].target_key, MODALITIES[m].persistence_key) if k)
        keys.update(k for k in PARTNER_KEYS.get(m, []) if held(k))
    keys.update(k for k in extra if held(k))
    return [k for k in BATCH_KEYS if k in keys]


def unit_text(modality: str, layout: Layout | None, channel: int | None = None) -> str:
    """A modality's unit as a printout says it: the modality's own (force: N), or its channels' distinct units in
    the robot's layout (proprio: "rad, rad/s"); velocity, proprio's change over one step, "per step".

    Args:
        modality: a name of MODALITIES.
        layout: the robot's; None: the units are said to be the robot's, unnamed.
        channel: one channel's unit only.
    """
    fixed = MODALITIES[modality].unit
    if fixed is not None:
        return fixed
    units = [] if layout is None else layout.units(modality)
    if channel is not None and channel < len(units):
        units = [units[channel]]
    text = ", ".join(dict.fromkeys("unitless" if u == "1" else u for u in units)) or "the robot's units"
    return f"{text} per step" if modality == "velocity" else text


def units(layout: Layout | None) -> dict[str, str]:
    """Every modality's unit as [`unit_text`][vtp.core.modalities.unit_text] says it, for the robot of ``layout``."""
    return {name: unit_text(name, layout) for name in MODALITIES}


def unit_groups(modality: str, layout: Layout) -> tuple[UnitGroup, ...]:
    """The unit groups a modality's RMSE is reported by: its channels of each unit in the robot's layout, for a
    modality whose units are the robot's (proprio); () for one of a single unit on every robot (force in N, flow
    in px), whose RMSE pools one unit already."""
    return () if MODALITIES[modality].unit is not None else layout.unit_groups(modality)
