"""The perception model (paper, "Perception model", Fig. 2): an action-conditioned VAE.

    s_t (one encoder per input modality) -> codes -> fusion -> encoded latent N(mu, sigma) -> z
    (z, a_t) -> action conditioning -> conditioned latent c -> one decoder per output modality -> s_t+1
                                                            -> contact head (optional) -> logit of each link's
                                                               contact at t+1
                                                            -> variance head (optional) -> log-variance of
                                                               each link's next-force error
                                                            -> next-distance head (optional) -> each link's
                                                               distance to the nearest box at t+1
    z -> distance head (optional, training only) -> each link's distance to the nearest box at t

Everything in and out is in standardised units (see vtp.data.normalization). Where the robot's layout declares
a channel's range (a touch sensor's force >= 0), ``in_range`` and ``clamp_to_range`` keep the predictions in it,
in physical units; the training loss reads the decoders' own outputs, whose gradient a clamp would cut off.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, NamedTuple

import torch
from torch import Tensor, nn

from vtp.core.layout import Layout
from vtp.core.modalities import INPUT_MODALITIES, MODALITIES, OUTPUT_MODALITIES
from vtp.data.normalization import Statistics
from vtp.model.blocks import ConvDecoder, ConvEncoder, mlp
from vtp.model.heads import Heads

# a block kind of vtp.core.modalities.ModalitySpec's ``encoder`` and ``decoder`` -> its builder, of the modality's
# channels, the network's config and the robot's layout: an encoder to a code, a decoder from the conditioned latent
ENCODERS = {
    "mlp": lambda n, c, layout: mlp(n, c.hidden_dim, c.code_dim, c.depth),
    "conv": lambda n, c, layout: ConvEncoder(n, c.code_dim, c.cnn_channels, layout.image_size),
}
DECODERS = {
    "mlp": lambda n, c, layout: mlp(c.latent_dim, c.hidden_dim, n, c.depth),
    "conv": lambda n, c, layout: ConvDecoder(c.latent_dim, n, c.cnn_channels, layout.image_size),
}


@dataclass(frozen=True)
class CVAEConfig:
    """The network's settings, each with its default, in one place: what a trained network is, which a checkpoint
    keeps (``hyper_parameters["network"]``) and vtp.model.trained.build_cvae builds again. LightningCLI takes it
    whole as PerceptionModule's ``network`` (``--model.init_args.network.latent_dim 8``).

    A setting belongs here when it changes the network's parameters or what its forward pass computes: its inputs
    and outputs, its sizes, the log-variance bounds, residual decoding, and the heads (their weights weigh losses,
    but a weight above 0 is what gives the network the head). How it is trained (beta, the learning rate, modality
    dropout, augmentation, noise) is PerceptionModule's, and the robot's sizes are the layout's.

    Args:
        inputs: the input modalities, of vision (the camera image), proprio, velocity (proprio's change over the
            last step) and force; one encoder each.
        outputs: the output modalities at t+1, of proprio, force and flow; one decoder each.
        latent_dim: size of the encoded and of the conditioned latent space.
        code_dim: size of each encoder's code, before fusion.
        hidden_dim: width of every MLP's hidden layers (encoders, fusion, conditioning, decoders, heads;
            docs/guides/recipe.md).
        depth: hidden layers per MLP (>= 1, so that fusion and conditioning are non-linear).
        cnn_channels: channels of the image encoder's convolutions, first to last (the flow decoder's, reversed).
        logvar_min: lower bound of every predicted log-variance (the encoded latent's, the variance head's).
        logvar_max: upper bound of every predicted log-variance.
        residual: predict an output that is also an input (proprioception) as a change of its state at t,
            s_t+1 = s_t + decoder(c); False decodes s_t+1 directly, as the paper's model does.
        heads: the optional heads' loss weights (vtp.model.heads.Heads; 0: no head): the contact head's
            (``contact_weight``, may be ``auto``), the distance head's (``distance_weight``, may be ``auto``), the
            variance head's (``variance_weight``) and the next-distance head's (``next_distance_weight``); see
            PerceptionModule for what each learns.
    """

    inputs: tuple[str, ...] = ("vision", "proprio")
    outputs: tuple[str, ...] = ("proprio", "force")
    latent_dim: int = 64
    code_dim: int = 64
    hidden_dim: int = 512
    depth: int = 1
    cnn_channels: tuple[int, ...] = (16, 32, 64, 128)
    logvar_min: float = -8.0
    logvar_max: float = 4.0
    residual: bool = True
    heads: Heads = field(default_factory=Heads)

    def __post_init__(self) -> None:
        for name in ("inputs", "outputs", "cnn_channels"):  # as given, so that check_modalities sees a string
            value = getattr(self, name)
            if isinstance(value, list):
                object.__setattr__(self, name, tuple(value))
        object.__setattr__(self, "heads", Heads.of(self.heads))

    @classmethod
    def of(cls, network: CVAEConfig | Mapping[str, Any]) -> CVAEConfig:
        """``network`` itself, or the config of a mapping of its settings (a checkpoint's).

        Args:
            network: a CVAEConfig, or its settings by name (``heads`` a mapping of weights); missing ones take
                their defaults.

        Returns:
            The config.

        Raises:
            TypeError: a setting that is not one of CVAEConfig's.
        """
        if isinstance(network, CVAEConfig):
            return network
        if unknown := sorted(set(network) - {f.name for f in fields(cls)}):
            raise TypeError(f"unknown network settings {unknown}; known: {[f.name for f in fields(cls)]}")
        return cls(**network)

    def replace(self, **changes: Any) -> CVAEConfig:
        """A copy with some settings changed.

        Args:
            **changes: settings by name; ``heads`` may be a mapping of only the weights that change.

        Returns:
            The new config.
        """
        if isinstance(heads := changes.get("heads"), Mapping):
            changes["heads"] = replace(self.heads, **heads)
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The config as plain data, lists for tuples: what a checkpoint's hyperparameters and hparams.yaml hold.

        Returns:
            Setting -> value, ``heads`` a dict of the weights.
        """
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


def check_modalities(kind: str, names: Sequence[str], allowed: Sequence[str]) -> list[str]:
    if isinstance(names, str):
        raise ValueError(f"{kind} modalities must be a list of names, got the string {names!r}")
    names = list(names)
    if not names:
        raise ValueError(f"no {kind} modalities given; choose from {list(allowed)}")
    for name in names:
        if name not in allowed:
            raise ValueError(f"unknown {kind} modality {name!r}; allowed: {list(allowed)}")
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate {kind} modalities in {names}")
    return names


def check_held(layout: Layout, inputs: Sequence[str], outputs: Sequence[str], heads: bool, distance: bool) -> None:
    """Refuse a modality, or a head, that the robot's samples do not hold: ValueError naming it."""
    held = set(layout.modalities)
    for kind, names in (("input", inputs), ("output", outputs)):
        if missing := [m for m in names if m not in held]:
            raise ValueError(f"{kind} modalities {missing} are not in this robot's data ({layout.describe()}); "
                             f"it holds {sorted(held - {'action'})}")
    if heads and "force" not in held:
        raise ValueError(f"the contact, variance and distance heads are the force sensors': this robot has none "
                         f"({layout.describe()})")
    if distance and not layout.partner:
        raise ValueError("the distance heads learn each sensor's distance to the nearest object "
                         f"(object_distance.npy), which this robot's data do not hold ({layout.describe()})")


def take(batch: Mapping[str, Tensor], key: str) -> Tensor:
    try:
        return batch[key]
    except KeyError:
        raise KeyError(f"batch has no {key!r} (it has {sorted(batch)})") from None


class CVAEOutput(NamedTuple):
    """What [`PerceptionCVAE.forward`][vtp.model.cvae.PerceptionCVAE.forward] returns: the predictions of s_t+1,
    the latents they came from and each optional head's output (None where the model has no such head).
    Everything is in standardised units."""

    predictions: dict[str, Tensor]  # output modality -> standardised prediction of s_t+1
    mu: Tensor  # encoded latent mean [B, latent_dim]
    logvar: Tensor  # encoded latent log-variance, within [logvar_min, logvar_max]
    z: Tensor  # encoded latent sample (mu itself when not sampling)
    c: Tensor  # conditioned latent [B, latent_dim]
    contact: Tensor | None = None  # logits [B, links] of each link's contact at t+1 (the contact head), or None
    distance: Tensor | None = None  # each link's distance to the nearest box at t [B, links] (the distance head)
    force_logvar: Tensor | None = None  # [B, links] log-variance of the force prediction's error (the variance head)
    # each link's distance to the nearest box at t+1 [B, links] (next-distance head)
    next_distance: Tensor | None = None


def clamp_to_range(x: Tensor, modality: str, layout: Layout) -> Tensor:
    """Values of a modality in physical units [..., channels], each clamped into the range ``layout`` declares for
    its channel; ``x`` itself where the layout declares none."""
    bounds = layout.bounds(modality)
    if bounds is None:
        return x
    low, high = (torch.as_tensor(b, dtype=x.dtype, device=x.device) for b in bounds)
    return torch.minimum(torch.maximum(x, low), high)  # Max and Min in ONNX, which take a bound per channel


def physical_in_range(outputs: Mapping[str, Tensor], layout: Layout) -> dict[str, Tensor]:
    """Predictions in physical units, named as vtp.model.trained.physical_outputs names them, each clamped into
    the range ``layout`` declares for its channels (``next_force`` of a touch sensor >= 0)."""
    out = dict(outputs)
    for m in OUTPUT_MODALITIES:
        if (name := MODALITIES[m].output_name) in out:
            out[name] = clamp_to_range(out[name], m, layout)
    return out


def in_range(out: CVAEOutput, norm: Statistics, layout: Layout) -> CVAEOutput:
    """A forward pass whose standardised predictions are clamped, in physical units, into the range ``layout``
    declares for their channels: what the metrics score, as the Predictor returns it. ``out`` itself where the
    layout declares no range for any of them."""
    ranged = [m for m in out.predictions if layout.bounds(m) is not None]
    if not ranged:
        return out
    predictions = dict(out.predictions)
    for m in ranged:
        predictions[m] = norm.standardize(m, clamp_to_range(norm.destandardize(m, predictions[m]), m, layout))
    return out._replace(predictions=predictions)


class PerceptionCVAE(nn.Module):
    """The action-conditioned VAE as a plain ``nn.Module``: one encoder per input modality, their codes fused into
    the encoded latent N(mu, sigma), the sample z conditioned on the action a_t, and one decoder per output
    modality from the conditioned latent, plus the optional heads (see the module's diagram).
    [`PerceptionModule`][vtp.model.module.PerceptionModule] trains it; the
    [`Predictor`][vtp.inference.predictor.Predictor] runs it on physical units.

    Raises:
        ValueError: a modality unknown, repeated or not in the robot's samples, a head the samples cannot
            train, or a size that is not positive.
    """

    def __init__(self, config: CVAEConfig, layout: Layout, droppable: Sequence[str] = ()):
        """
        Args:
            config: the network's settings (inputs, outputs, sizes, heads); their weights must be numbers.
            layout: the robot's (vtp.core.layout): the size of each modality, the camera's included.
            droppable: inputs that may be absent (modality dropout): each has a learned code that stands in for
                its encoder's where a sample lacks it; see [`encode`][vtp.model.cvae.PerceptionCVAE.encode].

        The heads, each on where ``config.heads`` gives it a weight above 0: the contact head decodes, from the
        conditioned latent, the logit of each finger link's contact at t+1 (a classifier beside the force
        regression, as Lee et al. 2019 predict contact); the distance head, from the encoded latent, each link's
        distance to the nearest box at t (a training target that asks the encoded state to hold where the boxes
        are, which only vision sees); the variance head, from the conditioned latent (detached: the head does not
        change the model), the log-variance of each link's next-force error in standardised units, bounded as the
        latent's (what the model expects to get wrong, for a planner that weighs it: vtp.control); the
        next-distance head, from the conditioned latent, each link's distance to the nearest box at t+1 (where the
        action takes the finger with respect to the boxes, which a planner reads ahead of a contact).
        """
        super().__init__()
        self.config = config
        self.inputs = check_modalities("input", config.inputs, INPUT_MODALITIES)
        self.outputs = check_modalities("output", config.outputs, OUTPUT_MODALITIES)
        self.layout = layout
        if "auto" in (config.heads.contact_weight, config.heads.distance_weight):
            config.heads.check(self.outputs)  # refuses auto, which the training module settles on its data
        has = config.heads.cvae_flags
        distance = has["distance_head"] or has["next_distance_head"]
        check_held(layout, self.inputs, self.outputs, any(has.values()), distance)
        config.heads.check(self.outputs)
        dims = layout.dims
        latent_dim, code_dim, hidden_dim, depth = config.latent_dim, config.code_dim, config.hidden_dim, config.depth
        cnn_channels, logvar_min, logvar_max = config.cnn_channels, config.logvar_min, config.logvar_max
        for name, value in (("latent_dim", latent_dim), ("code_dim", code_dim), ("hidden_dim", hidden_dim)):
            if value < 1:
                raise ValueError(f"{name} must be >= 1, got {value}")
        if depth < 1:
            raise ValueError(f"depth must be >= 1 so that fusion and conditioning are non-linear, got {depth}")
        if not cnn_channels or min(cnn_channels) < 1:
            raise ValueError(f"cnn_channels must be a non-empty list of positive widths, got {list(cnn_channels)}")
        if not logvar_min < logvar_max:
            raise ValueError(f"logvar_min ({logvar_min}) must be below logvar_max ({logvar_max})")
        self.latent_dim, self.logvar_min, self.logvar_max = latent_dim, logvar_min, logvar_max
        # an output that is also an input is predicted as a change of its state at t: s_t+1 = s_t + decoder(c)
        self.residual = [m for m in self.outputs if m in self.inputs] if config.residual else []

        def encoder(m: str) -> nn.Module:
            return ENCODERS[MODALITIES[m].encoder](dims[m], config, layout)

        def decoder(m: str) -> nn.Module:
            return DECODERS[MODALITIES[m].decoder](dims[m], config, layout)

        self.encoders = nn.ModuleDict({m: encoder(m) for m in self.inputs})
        if unknown := sorted(set(droppable) - set(self.inputs)):
            raise ValueError(f"droppable inputs {unknown} are not inputs; inputs: {self.inputs}")
        self.absent_codes = nn.ParameterDict({m: nn.Parameter(torch.zeros(code_dim)) for m in self.inputs
                                              if m in droppable})
        self.fusion = mlp(code_dim * len(self.inputs), hidden_dim, 2 * latent_dim, depth)
        self.conditioning = mlp(latent_dim + dims["action"], hidden_dim, latent_dim, depth)
        self.decoders = nn.ModuleDict({m: decoder(m) for m in self.outputs})
        links = dims.get("force", 0)  # the heads predict one value per contact sensor
        self.contact_head = mlp(latent_dim, hidden_dim, links, depth) if has["contact_head"] else None
        self.distance_head = mlp(latent_dim, hidden_dim, links, depth) if has["distance_head"] else None
        self.variance_head = mlp(latent_dim, hidden_dim, links, depth) if has["variance_head"] else None
        self.next_distance_head = mlp(latent_dim, hidden_dim, links, depth) if has["next_distance_head"] else None

    @property
    def predicts_distance(self) -> bool:
        """Whether a head predicts each link's distance to the boxes (the state's, or the next step's)."""
        return self.distance_head is not None or self.next_distance_head is not None

    def bound_logvar(self, raw: Tensor) -> Tensor:
        """Smoothly squash into [logvar_min, logvar_max]; slope 1 at the midpoint, so near-identity there.

        Args:
            raw: unbounded log-variances, of any shape.

        Returns:
            The bounded log-variances, of the same shape.
        """
        mid, half = (self.logvar_max + self.logvar_min) / 2, (self.logvar_max - self.logvar_min) / 2
        return mid + half * torch.tanh((raw - mid) / half)

    def force_logvar(self, c: Tensor) -> Tensor | None:
        """The variance head's log-variance of each link's next-force error.

        Args:
            c: conditioned latents [B, latent_dim]; the head reads them detached.

        Returns:
            [B, links] bounded log-variances in standardised units; None for a model without the head.
        """
        return None if self.variance_head is None else self.bound_logvar(self.variance_head(c.detach()))

    def encode(self, batch: Mapping[str, Tensor], absent: Mapping[str, Tensor] | None = None) -> tuple[Tensor, Tensor]:
        """The encoded latent's distribution.

        Args:
            batch: the state at t, standardised, by modality; a droppable input missing from it is absent for
                every sample.
            absent: {input: bool [B]}: the samples that lack a droppable input (training's modality dropout).

        Returns:
            (mu, logvar), each [B, latent_dim].

        Raises:
            KeyError: an input the batch lacks that is not droppable.
        """
        codes = [self._code(m, batch, (absent or {}).get(m)) for m in self.inputs]
        mu, raw_logvar = self.fusion(torch.cat(codes, dim=-1)).chunk(2, dim=-1)
        return mu, self.bound_logvar(raw_logvar)

    def _code(self, m: str, batch: Mapping[str, Tensor], absent: Tensor | None) -> Tensor:
        if m not in batch and m in self.absent_codes:
            return self.absent_codes[m].expand(len(take(batch, "action")), -1)
        code = self.encoders[m](take(batch, m))
        if absent is not None:
            code = torch.where(absent[:, None], self.absent_codes[m].to(code), code)
        return code

    def condition(self, z: Tensor, action: Tensor) -> Tensor:
        """The conditioned latent: the latent and the action through the conditioning MLP.

        Args:
            z: encoded latents [B, latent_dim].
            action: standardised actions a_t [B, action channels].

        Returns:
            The conditioned latents c [B, latent_dim].
        """
        return self.conditioning(torch.cat([z, action], dim=-1))

    def decode(self, c: Tensor, batch: Mapping[str, Tensor] | None = None) -> dict[str, Tensor]:
        """Predictions of s_t+1 from the conditioned latent.

        Args:
            c: conditioned latents [B, latent_dim].
            batch: the state at t, which residual outputs are added to; where a droppable input is absent from
                it, the output that is its change is not predicted.

        Returns:
            Output modality -> standardised prediction of s_t+1.

        Raises:
            ValueError: a residual output and no ``batch``.
        """
        out = {m: self.decoders[m](c) for m in self.outputs}
        for m in self.residual:
            if batch is None:
                raise ValueError(f"{m} is predicted as a change of its input: decode(c, batch) needs the batch")
            if m not in batch and m in self.absent_codes:
                del out[m]
                continue
            out[m] = out[m] + take(batch, m)
        return out

    def forward(self, batch: Mapping[str, Tensor], sample: bool = True, absent: Mapping[str, Tensor] | None = None,
                noise: Tensor | None = None) -> CVAEOutput:
        """Encode, sample, condition on the action and decode: one step of the model.

        Args:
            batch: the state at t and the action, standardised, by modality.
            sample: z = mu + eps sigma (training); False: z = mu.
            absent: {input: bool [B]}: the samples that lack a droppable input, as in
                [`encode`][vtp.model.cvae.PerceptionCVAE.encode].
            noise: eps [B, latent_dim] to sample with (vtp.model.noise); None: drawn from torch's generator.

        Returns:
            The predictions, latents and head outputs.
        """
        mu, logvar = self.encode(batch, absent)
        if sample:
            eps = torch.randn_like(mu) if noise is None else noise.to(mu)
            z = mu + eps * torch.exp(0.5 * logvar)
        else:
            z = mu
        c = self.condition(z, take(batch, "action"))
        contact = self.contact_head(c) if self.contact_head is not None else None
        distance = self.distance_head(z) if self.distance_head is not None else None
        next_distance = self.next_distance_head(c) if self.next_distance_head is not None else None
        return CVAEOutput(self.decode(c, batch), mu, logvar, z, c, contact, distance, self.force_logvar(c),
                          next_distance)

    def latents(self, batch: Mapping[str, Tensor]) -> tuple[Tensor, Tensor]:
        """The encoded and the conditioned latent from the mean, no sampling: for the analysis tools.

        Gradients flow (for gradient-based probes); wrap calls in torch.no_grad() otherwise.

        Args:
            batch: the state at t and the action, standardised, by modality.

        Returns:
            (mu, c), each [B, latent_dim].
        """
        mu, _ = self.encode(batch)
        return mu, self.condition(mu, take(batch, "action"))
