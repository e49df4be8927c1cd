"""The modalities, one spec each: what the data, the model, the metrics, the Predictor and the export know of one.

A [`ModalitySpec`][vtp.core.modalities.ModalitySpec] says everything vtp does with one modality: its files in a
sample at t and at t+1, its dtype and shape (from the robot's layout), its units and channel names (the layout's),
how it is standardised and restored, how a derived one is computed, how the mirror image changes it, which encoder
and decoder it takes, whether it may be an input and an output, and its names as a batch key, a target, an output
and an argument of the Predictor. Every other module asks the spec; none names a modality to decide what to do.

- A *modality* (``MODALITIES``) is what the model takes or predicts: ``vision``, ``proprio``, ``velocity``,
  ``force``, ``flow``, the ``action`` that conditions it, and ``distance`` (each sensor's distance to the nearest
  object, a training target of the distance heads).
- A *batch key* (``BATCH_KEYS``) is one tensor of a batch: a modality at t (``proprio``), its value at t+1
  (``next_proprio``), and the partner keys beside them (``object_force``). Each names its file in a shard and the
  modality whose statistics standardise it.
- An *output* is one prediction in physical units: a modality's (``next_proprio``), a head's (``HEAD_OUTPUTS``)
  or a latent (``LATENT_OUTPUTS``).

[`register_modality`][vtp.core.modalities.register_modality] adds a spec from outside the package: a robot's own
vector sensor (a wrist force-torque sensor, say) then needs no edit to ``vtp/``. The tables below
(``MODALITIES``, ``BATCH_KEYS``, ``TARGET_KEYS``, ...) are views of the specs, updated in place on registration.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from vtp.core.schema import OBJECT_DISTANCE_CLIP

if TYPE_CHECKING:
    from vtp.core.layout import Channels, Layout, UnitGroup

VECTOR, IMAGE = "vector", "image"
MIRRORS = ("unchanged", "signed", "flip", "flip_flow")  # what the robot's mirror image does to a modality


@dataclass(frozen=True)
class ModalitySpec:
    """One modality, and everything vtp does with it.

    Attributes:
        name: the modality's name (its batch key at t; ``proprio``).
        kind: ``vector`` (channels the robot's layout names, [B, C]) or ``image`` (the camera's size, [H, W, C]).
        file: its file in a sample at t (``proprio.npy``); None where derived or where it has no value at t.
        next_file: its file at t+1 (``next_proprio.npy``; flow's target ``flow.npy``); None: no value at t+1.
        key: its batch key at t; None: the name.
        next_key: the batch key of its value at t+1, its target where it is an output; None: ``next_{key}``.
        argument: its argument of vtp.Predictor; None: its name.
        output_as: its prediction's name everywhere (`vtp predict`'s npz, the ONNX graph); None: its target key.
        input: whether a model may take it as an input.
        output: whether a model may predict it.
        persistence: whether its value at t is the persistence baseline's prediction of its next value.
        required: whether every robot's layout holds it (proprio, action).
        optional_vector: whether it is a vector a robot's layout may hold (force, a registered sensor).
        source: the modality whose channels (and file) a derived one reads (velocity: proprio); None: its own.
        derive: how a derived modality is computed: ``previous`` (the source at t minus the episode's previous
            step's, 0 at an episode's first step) or ``next`` (its next value is its file's at the episode's next
            step, NaN at the last); None: read from its files.
        needs: the layout's attribute that must be set for samples to hold it (``image_size``, ``flow``,
            ``partner``); None: its channels in the layout say.
        contact: whether its channels are contact sensors (force): the contact, variance and distance heads, the
            contact metrics and the contact threshold are its.
        partners: batch keys beside it, read from their own ``{key}.npy`` where the layout has partner forces,
            standardised with this modality's statistics (force's ``object_force``, ``next_object_force``).
        dtype: the stored dtype (float32; uint8 for the camera; float16 for flow).
        image_channels: an image's channels; their names in ``channel_names``.
        channel_names: an image's channel names (r, g, b; dx, dy).
        unit: a fixed unit of every robot's, where it is physics rather than the robot (RGB 0-255, px, m for a
            distance clipped to OBJECT_DISTANCE_CLIP); None: each channel's own, as the layout gives it.
        required_unit: the only unit its channels may have in a layout (force: N, normal forces).
        unit_note: said after its units (velocity: ``per step``).
        stats: the modality whose dataset statistics standardise it (velocity: proprio's); None: its own.
        zero_mean: standardise by the statistics' std only, centred at zero (velocity, a change of proprio).
        fixed_scale: standardise by this scale, centred at zero, with no statistics (a distance over its clip).
        pixel_scale: divide the stored values by this before the statistics (the camera's 255).
        zero_centred: its dataset statistics are taken about zero (no motion, no contact), not the mean.
        pooled: its dataset statistics share one std over all channels.
        mirror: what the mirror image does: ``unchanged``, ``signed`` (the layout's mirror signs of the source's
            channels), ``flip`` (the image's columns), ``flip_flow`` (the columns, and dx negated).
        encoder: its encoder's kind as an input (``mlp``, ``conv``: vtp.model.cvae.ENCODERS builds it).
        decoder: its decoder's kind as an output (``mlp``, ``conv``: vtp.model.cvae.DECODERS builds it).
        motion_of: the image modality whose motion from t to t+1 its prediction is (flow: vision's), which a
            rollout warps by it to feed the next frame back; None: it describes no image's motion.
    """

    name: str
    kind: str = VECTOR
    file: str | None = None
    next_file: str | None = None
    key: str | None = None
    next_key: str | None = None
    argument: str | None = None
    output_as: str | None = None
    input: bool = False
    output: bool = False
    persistence: bool = False
    required: bool = False
    optional_vector: bool = False
    source: str | None = None
    derive: str | None = None
    needs: str | None = None
    contact: bool = False
    partners: tuple[str, ...] = ()
    dtype: str = "float32"
    image_channels: int = 0
    channel_names: tuple[str, ...] = ()
    unit: str | None = None
    required_unit: str | None = None
    unit_note: str = ""
    stats: str | None = None
    zero_mean: bool = False
    fixed_scale: float | None = None
    pixel_scale: float = 1.0
    zero_centred: bool = False
    pooled: bool = False
    mirror: str = "unchanged"
    encoder: str | None = None
    decoder: str | None = None
    motion_of: str | None = None

    def __post_init__(self):
        if self.kind not in (VECTOR, IMAGE):
            raise ValueError(f"modality {self.name!r}: kind {self.kind!r}, not {VECTOR!r} or {IMAGE!r}")
        if self.mirror not in MIRRORS:
            raise ValueError(f"modality {self.name!r}: mirror {self.mirror!r}, not one of {MIRRORS}")
        if self.input and self.encoder is None or self.output and self.decoder is None:
            raise ValueError(f"modality {self.name!r}: an input needs an encoder and an output a decoder")
        if self.derive not in (None, "previous", "next"):
            raise ValueError(f"modality {self.name!r}: derive {self.derive!r}, not 'previous' or 'next'")

    # --- names -----------------------------------------------------------------------------------------------

    @property
    def batch_key(self) -> str:
        """Its batch key at t."""
        return self.key or self.name

    @property
    def target_key(self) -> str | None:
        """The batch key of its value at t+1, its target (outputs); None: it has none."""
        if self.next_file is None and self.derive != "next":
            return None
        return self.next_key or f"next_{self.batch_key}"

    @property
    def output_name(self) -> str | None:
        """The name of its prediction everywhere (outputs only)."""
        return (self.output_as or self.target_key) if self.output else None

    @property
    def persistence_key(self) -> str | None:
        """The batch key of its value at t, the persistence baseline's prediction; None: no such baseline."""
        return self.batch_key if self.persistence else None

    @property
    def argument_name(self) -> str:
        """Its argument of vtp.Predictor (its file in the shards where not its name: ``rgb``)."""
        return self.argument or self.name

    @property
    def stats_name(self) -> str:
        """The modality whose statistics standardise it."""
        return self.stats or self.name

    @property
    def own_stats(self) -> bool:
        """Whether dataset.json holds statistics of its own for it (not borrowed, not a fixed scale)."""
        return self.stats is None and self.fixed_scale is None

    @property
    def image(self) -> bool:
        """Whether it is an image (the camera's size, channels first in a batch) rather than a vector."""
        return self.kind == IMAGE

    @property
    def channels_of(self) -> str:
        """The modality whose layout channels it has (itself, or its source's)."""
        return self.source or self.name

    # --- what a robot's layout gives it -------------------------------------------------------------------

    def held(self, layout: Layout) -> bool:
        """Whether a robot of ``layout``'s samples hold it (derived ones: their source): what a model may take or
        predict on its data.

        Args:
            layout: the robot's.

        Returns:
            True where the layout sets what it needs and names its channels (or the camera, for an image).
        """
        if self.needs is not None and not getattr(layout, self.needs):
            return False
        if self.kind == IMAGE:
            return layout.image_size is not None
        return layout.vectors.get(self.channels_of) is not None

    def channels(self, layout: Layout) -> Channels | None:
        """Its channels in ``layout``: their names and units, which are the robot's, never the spec's.

        Args:
            layout: the robot's.

        Returns:
            A vector's channels (its source's, for a derived one); None for an image or where the layout lacks it.
        """
        return layout.vectors.get(self.channels_of) if self.kind == VECTOR else None

    def size(self, layout: Layout) -> int:
        """Its channels' count in ``layout``: the width of its encoder's input and its decoder's output.

        Args:
            layout: the robot's.

        Returns:
            A vector's length, or an image's channels (3 colours, 2 flow components).
        """
        return self.image_channels if self.kind == IMAGE else len(layout.vectors[self.channels_of])

    def shape(self, layout: Layout) -> tuple[int, ...]:
        """One sample's shape as the shards store it, which the writer and the integrity checks hold files to.

        Args:
            layout: the robot's.

        Returns:
            [C] for a vector, [H, W, C] for an image.
        """
        if self.kind == IMAGE:
            return (layout.image_size, layout.image_size, self.image_channels)
        return (self.size(layout),)

    def names(self, layout: Layout) -> list[str]:
        """Its channels' names in ``layout``, as the per-channel metrics and the printouts name them.

        Args:
            layout: the robot's.

        Returns:
            The layout's names of a vector's channels, an image's own (r, g, b); [] where the layout lacks it.
        """
        if self.kind == IMAGE:
            return list(self.channel_names)
        channels = self.channels(layout)
        return [] if channels is None else list(channels.names)

    def units(self, layout: Layout) -> list[str]:
        """Each of its channels' unit in ``layout``, as the metrics and the Predictor's checks say them.

        Args:
            layout: the robot's.

        Returns:
            One unit per channel (the spec's fixed unit for every channel, where it has one); [] for an image or
                where the layout lacks it.
        """
        channels = self.channels(layout)
        if channels is None:
            return []
        return [self.unit] * len(channels) if self.unit is not None else list(channels.units)

    def files(self, layout: Layout) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
        """Its files in a sample of ``layout``: what the writer writes and the reader decodes for it.

        Args:
            layout: the robot's.

        Returns:
            file -> (dtype, shape), its partners' included; {} where not held or derived from the previous step.
        """
        if not self.held(layout) or self.derive == "previous":
            return {}
        kind = (np.dtype(self.dtype), self.shape(layout))
        out = {f: kind for f in (self.file, self.next_file) if f is not None}
        if layout.partner:
            out |= {f"{key}.npy": kind for key in self.partners}
        return out


class BatchKey(NamedTuple):
    """A batch key's file in the shards, the modality whose rule standardises it (its spec's), and whether it is an
    image."""

    file: str
    stats: str
    image: bool = False

    @property
    def modality(self) -> str:
        """The modality it belongs to."""
        return self.stats


class HeadOutput(NamedTuple):
    """A head's prediction: the output's name, its unit and what it is."""

    name: str
    unit: str
    meaning: str


# the specs, in registration order: the order of dataset.json's statistics and of the layout's optional vectors
SPECS: dict[str, ModalitySpec] = {}
# views of the specs, updated in place by register_modality
MODALITIES: dict[str, ModalitySpec] = SPECS
INPUT_MODALITIES: list[str] = []
OUTPUT_MODALITIES: list[str] = []
BATCH_KEYS: dict[str, BatchKey] = {}
TARGET_KEYS: dict[str, str] = {}  # output modality -> the batch key of its target (flow: from t to t+1)
PARTNER_KEYS: dict[str, list[str]] = {}  # modality -> keys it also takes where the dataset holds them (schema 2)
NEXT_STEP_KEYS: dict[str, str] = {}  # key -> the key whose value at the episode's next step it is
PREVIOUS_STEP_KEYS: dict[str, str] = {}  # key -> the key of whose change since the previous step it is

# head (PerceptionCVAE's) -> its output, in the order the outputs list them
HEAD_OUTPUTS = {
    "contact": HeadOutput("next_contact", "probability", "each link's probability of contact at t+1"),
    "variance": HeadOutput("next_force_std", "N", "the standard deviation of each link's next-force error"),
    "next_distance": HeadOutput("next_object_distance", "m", "each link's distance to the nearest box at t+1"),
}
LATENT_OUTPUTS = ("encoded", "conditioned")


def register_modality(spec: ModalitySpec) -> ModalitySpec:
    """Register a modality, so that layouts, datasets, models, the Predictor and the export take it.

    A vector sensor of a robot's own (``ModalitySpec("wrench", file="wrench.npy", next_file="next_wrench.npy",
    input=True, output=True, persistence=True, optional_vector=True, encoder="mlp", decoder="mlp")``) then
    needs no edit to ``vtp/``: a layout gives its channels (``Layout(..., vectors={"wrench": Channels(...)})``),
    `DatasetWriter` writes it, and a model takes and predicts it. Registering the same spec again is a no-op.

    Args:
        spec: the modality's spec.

    Returns:
        The spec.

    Raises:
        ValueError: another spec of the same name, or one whose batch keys or files another spec has.
    """
    if (known := SPECS.get(spec.name)) is not None:
        if known == spec:
            return spec
        raise ValueError(f"modality {spec.name!r} is registered already, with another spec")
    keys = _batch_keys(spec)
    if clash := sorted(set(keys) & set(BATCH_KEYS)):
        raise ValueError(f"modality {spec.name!r}: batch keys {clash} are another modality's")
    SPECS[spec.name] = spec
    BATCH_KEYS.update(keys)
    if spec.input:
        INPUT_MODALITIES.append(spec.name)
    if spec.output:
        OUTPUT_MODALITIES.append(spec.name)
        TARGET_KEYS[spec.name] = spec.target_key
    if spec.partners:
        PARTNER_KEYS[spec.name] = list(spec.partners)
    if spec.derive == "next":
        NEXT_STEP_KEYS[spec.target_key] = spec.batch_key
    if spec.derive == "previous":
        PREVIOUS_STEP_KEYS[spec.batch_key] = SPECS[spec.source].batch_key
    return spec


def unregister_modality(name: str) -> None:
    """Remove a modality that [`register_modality`][vtp.core.modalities.register_modality] added (a test's, a
    plugin's for a while); vtp's own stay.

    Args:
        name: the modality's name.

    Raises:
        ValueError: a modality vtp itself defines, or one not registered.
    """
    spec = SPECS.get(name)
    if spec is None or name in BUILT_IN:
        raise ValueError(f"modality {name!r} is {'built in' if spec else 'not registered'}: nothing to unregister")
    for key in _batch_keys(spec):
        del BATCH_KEYS[key]
    for table in (INPUT_MODALITIES, OUTPUT_MODALITIES):
        if name in table:
            table.remove(name)
    for table in (TARGET_KEYS, PARTNER_KEYS):
        table.pop(name, None)
    NEXT_STEP_KEYS.pop(spec.target_key, None)
    PREVIOUS_STEP_KEYS.pop(spec.batch_key, None)
    del SPECS[name]


def _batch_keys(spec: ModalitySpec) -> dict[str, BatchKey]:
    """A spec's batch keys: its value at t, at t+1, and its partners'."""
    image, name = spec.kind == IMAGE, spec.name
    source = SPECS[spec.source].file if spec.source else None
    out = {}
    if spec.file is not None or source is not None:
        out[spec.batch_key] = BatchKey(spec.file or source, name, image)
    if spec.target_key is not None:
        out[spec.target_key] = BatchKey(spec.next_file or spec.file, name, image)
    for key in spec.partners:
        out[key] = BatchKey(f"{key}.npy", name, image)
    return out


def spec_of_key(key: str) -> ModalitySpec:
    """The spec of the modality a batch key belongs to (``next_force`` -> force's)."""
    return SPECS[BATCH_KEYS[key].modality]


def motion_output(image: str, outputs: Iterable[str]) -> str | None:
    """The output among ``outputs`` whose prediction is the motion of modality ``image`` (vision: flow).

    Args:
        image: an image modality (the camera's).
        outputs: a model's outputs (a name that is no modality's, a head's, say, describes none).

    Returns:
        Its name; None where no output describes that image's motion.
    """
    return next((m for m in outputs if m in SPECS and SPECS[m].motion_of == image), None)


def vector_specs() -> list[ModalitySpec]:
    """The specs of the vectors a layout names channels of: the required ones first, then the optional, in
    registration order (the order dataset.json's ``modalities`` lists them)."""
    own = [s for s in SPECS.values() if s.kind == VECTOR and s.source is None and (s.required or s.optional_vector)]
    return [s for s in own if s.required] + [s for s in own if not s.required]


for _spec in (
    ModalitySpec("proprio", file="proprio.npy", next_file="next_proprio.npy", input=True, output=True,
                 persistence=True, required=True, mirror="signed", encoder="mlp", decoder="mlp"),
    ModalitySpec("force", file="force.npy", next_file="next_force.npy", input=True, output=True, persistence=True,
                 optional_vector=True, contact=True, partners=("object_force", "next_object_force"), required_unit="N",
                 zero_centred=True, pooled=True, encoder="mlp", decoder="mlp"),
    ModalitySpec("action", file="action.npy", required=True, mirror="signed"),
    ModalitySpec("vision", IMAGE, file="rgb.npy", next_file="next_rgb.npy", argument="rgb", input=True,
                 needs="image_size", dtype="uint8", image_channels=3, channel_names=("r", "g", "b"),
                 unit="RGB 0-255", pixel_scale=255.0, mirror="flip", encoder="conv"),
    ModalitySpec("flow", IMAGE, next_file="flow.npy", next_key="flow", output=True, needs="flow", dtype="float16",
                 image_channels=2, channel_names=("dx", "dy"), unit="px", zero_centred=True, pooled=True,
                 mirror="flip_flow", decoder="conv", motion_of="vision"),
    ModalitySpec("velocity", source="proprio", derive="previous", input=True, unit_note="per step",
                 stats="proprio", zero_mean=True, mirror="signed", encoder="mlp"),
    ModalitySpec("distance", file="object_distance.npy", key="object_distance", source="force", derive="next",
                 needs="partner", unit="m", fixed_scale=OBJECT_DISTANCE_CLIP),
):
    register_modality(_spec)
BUILT_IN = frozenset(SPECS)  # vtp's own modalities, which unregister_modality leaves alone


def output_names(outputs: Sequence[str], heads: Iterable[str] = ()) -> list[str]:
    """Every output of a model of output modalities ``outputs`` and heads ``heads``, in order: the modalities'
    predictions, the heads', then the two latents."""
    heads = set(heads)
    return ([SPECS[m].output_name for m in outputs] + [h.name for k, h in HEAD_OUTPUTS.items() if k in heads]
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
        keys.update(k for k in (SPECS[m].target_key, SPECS[m].persistence_key) if k)
        keys.update(k for k in PARTNER_KEYS.get(m, []) if held(k))
    keys.update(k for k in extra if held(k))
    return [k for k in BATCH_KEYS if k in keys]


def unit_text(modality: str, layout: Layout | None, channel: int | None = None) -> str:
    """A modality's unit as a printout says it: a fixed one (flow: px), or its channels' distinct units in the
    robot's layout (proprio: "rad, rad/s"; force: N); a derived one's note after them (velocity: "per step").

    Args:
        modality: a name of MODALITIES.
        layout: the robot's; None: the unit a spec requires, or the robot's units, unnamed.
        channel: one channel's unit only.
    """
    spec = SPECS[modality]
    if spec.kind == IMAGE and spec.unit is not None:
        return spec.unit
    units = [] if layout is None else spec.units(layout)
    if not units and (spec.unit or spec.required_unit):
        return spec.unit or spec.required_unit
    if channel is not None and channel < len(units):
        units = [units[channel]]
    text = ", ".join(dict.fromkeys("unitless" if u == "1" else u for u in units)) or "the robot's units"
    return f"{text} {spec.unit_note}" if spec.unit_note else text


def units(layout: Layout | None) -> dict[str, str]:
    """Every modality's unit as [`unit_text`][vtp.core.modalities.unit_text] says it, for the robot of ``layout``."""
    return {name: unit_text(name, layout) for name in MODALITIES}


def unit_groups(modality: str, layout: Layout) -> tuple[UnitGroup, ...]:
    """The unit groups a modality's RMSE is reported by: its channels of each unit in the robot's layout, for a
    modality whose units are the robot's (proprio); () for one of a single unit on every robot (force in N, flow
    in px), whose RMSE pools one unit already."""
    spec = SPECS[modality]
    if spec.kind == IMAGE or spec.unit is not None or spec.required_unit is not None:
        return ()
    return layout.unit_groups(modality)
