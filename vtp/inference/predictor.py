"""``vtp.Predictor``: a trained checkpoint as a function of physical inputs, for use outside Lightning.

    predictor = Predictor.from_checkpoint("runs/vision_prop/version_0/checkpoints/last.ckpt")
    out = predictor.predict(rgb=rgb, proprio=proprio, action=action)   # numpy or torch, one sample or a batch
    out["next_proprio"], out["next_force"]                             # proprio's units, N

The inputs are those the model was trained on, in the units and dtypes the shards store them
of the robot it was trained on (its layout, vtp.core.layout, kept in the checkpoint; ``predictor.layout``):
each input modality is one argument, named as its file in the shards (vision -> ``rgb``, uint8 [S, S, 3] for
the camera's S pixels; the others by their modality name, e.g. ``proprio``, float32 [P] for its P channels),
then ``action`` (float32 [A]); our simulated finger's are [64, 64, 3], [23] and [3]. They are standardised with the
checkpoint's own statistics (vtp.data.normalization.Statistics), the code that standardises the training batches,
and the predictions come back in physical units, as ``vtp predict`` writes them: ``next_proprio`` (each channel in
its unit of the layout: rad and m for our finger), ``next_force`` (N),
``flow`` (px, [S, S, 2], where trained), ``next_contact`` (each link's probability of contact at t+1, where
the model has a contact head), ``next_force_std`` (N, the standard deviation of each link's force error, where
it has a variance head), ``next_object_distance`` (m, each link's distance to the nearest box at t+1, where it
has a next-distance head), and the ``encoded`` and ``conditioned`` latents. The latent is
its mean (no sampling), so a prediction is deterministic. A channel whose range the layout declares (a touch
sensor's force >= 0) is predicted within it.

``PredictorGraph`` (vtp.inference.graph) is that computation as one plain module of tensors (no Python-side
checks), which ``vtp export`` traces into ONNX and TorchScript; [`Predictor`][vtp.inference.predictor.Predictor]
adds the checks of shapes, dtypes and units, and the numpy/torch and one-sample/batch conveniences.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from vtp.core.modalities import MODALITIES, VECTOR, unit_text
from vtp.data.normalization import MIN_STD
from vtp.inference.graph import InputSpec, PredictorGraph, input_specs

# a float input this many training standard deviations from the training mean is taken for a unit mistake
UNIT_CHECK_STD = 100.0


class InputError(ValueError):
    """An input of the wrong name, shape, dtype or units."""


def _derived_input(spec: InputSpec) -> str:
    """What an input that no sensor reads is, and how to make it, for the message that asks for it ("" for a
    sensor's own reading)."""
    modality = MODALITIES[spec.key]
    if modality.derive != "previous":
        return ""
    source = modality.source
    return (f", {source}_t - {source}_t-1: each {source} channel's change over the last step, in {spec.unit} (0 at "
            f"an episode's first step), as the training data's {spec.name}; give {spec.name}={source} - "
            f"previous_{source}")


class Predictor:
    """Predictions of a trained model from physical inputs; see the module's docstring. Calling the predictor
    is [`predict`][vtp.inference.predictor.Predictor.predict].

    Args:
        module: a trained [`PerceptionModule`][vtp.model.module.PerceptionModule] (what
            [`from_checkpoint`][vtp.inference.predictor.Predictor.from_checkpoint] reads).
        device: where the model runs ("cpu", "cuda", ...).
        check_units: refuse a float input more than ``UNIT_CHECK_STD`` training standard deviations from the
            training mean (degrees for radians, cm for m); False predicts from any finite input.

    Attributes:
        layout: the robot the model was trained on (vtp.core.layout.Layout): the inputs' sizes.
        inputs: the inputs' names, in the order positional arguments take them (``rgb``, ``proprio``, ...,
            ``action``).
        outputs: the names of the predictions [`predict`][vtp.inference.predictor.Predictor.predict] returns.
        device: the device the model runs on.
    """

    def __init__(self, module: nn.Module, device: str | torch.device = "cpu", check_units: bool = True):
        self.module = module.eval()
        self.device = torch.device(device)
        self.graph = PredictorGraph(module).eval().to(self.device)
        self.layout = module.model.layout  # the robot it was trained on: the inputs' sizes
        self.specs = input_specs(list(module.model.inputs), self.layout)
        self.inputs = [s.name for s in self.specs]
        self.outputs = list(self.graph.output_names)
        self.check_units = check_units
        self._affine = self._input_affine()

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = "cpu",
                        check_units: bool = True) -> Predictor:
        """The model of a `vtp fit` checkpoint, read weights-only: loading it runs no code from the file.

        Args:
            path: the checkpoint (``runs/NAME/version_N/checkpoints/*.ckpt``).
            device: where the model runs.
            check_units: as for the class.

        Returns:
            The predictor.

        Raises:
            CheckpointError: a file that is missing, not a checkpoint or not a `vtp fit` model's, in one line.
        """
        from vtp.inference.loading import load_cvae

        return cls(load_cvae(path), device=device, check_units=check_units)

    def __repr__(self) -> str:
        args = ", ".join(f"{s.name}: {s.describe()}" for s in self.specs)
        return f"Predictor({args}) -> {', '.join(self.outputs)}"

    # --- the statistics, as standardisation applies them ---------------------------------------------------

    def _input_affine(self) -> dict[str, tuple[Tensor, Tensor]]:
        """(mean, std) of each float input, in physical units, as the checkpoint's statistics apply them
        (z = (x - mean) / std)."""
        stats = self.graph.stats
        return {spec.key: tuple(t.to(self.device) for t in stats.affine(spec.key)) for spec in self.specs
                if spec.dtype.kind == "f"}

    def example_inputs(self, batch_size: int | None = None, seed: int = 0) -> dict[str, np.ndarray]:
        """Random inputs in physical units: float inputs drawn around the training mean, within its std; images
        uniform.

        Args:
            batch_size: the batch's size; None: one sample, without a batch dim.
            seed: the draw's seed.

        Returns:
            Input name -> array, in the dtypes [`predict`][vtp.inference.predictor.Predictor.predict] takes.
        """
        rng = np.random.default_rng(seed)
        n = 1 if batch_size is None else batch_size
        out = {}
        for spec in self.specs:
            if spec.dtype.kind == "f":
                mean, std = (t.cpu().numpy() for t in self._affine[spec.key])
                value = mean + std * rng.standard_normal((n, *spec.shape))
            else:
                value = rng.integers(0, 256, (n, *spec.shape))
            value = value.astype(spec.dtype)
            out[spec.name] = value[0] if batch_size is None else value
        return out

    # --- checks --------------------------------------------------------------------------------------------

    def _signature(self) -> str:
        return f"({', '.join(self.inputs)})"

    def _bind(self, args: tuple, kwargs: Mapping[str, Any]) -> dict[str, Any]:
        if len(args) > len(self.inputs):
            raise InputError(f"{len(args)} positional inputs given; this model takes {len(self.inputs)}: "
                             f"{self._signature()}")
        bound = dict(zip(self.inputs, args))
        for name, value in kwargs.items():
            if name not in self.inputs:
                raise InputError(f"this model does not take {name!r}; it takes {self._signature()}")
            if name in bound:
                raise InputError(f"{name!r} given twice (positionally and by name)")
            bound[name] = value
        droppable = set(self.module.model.absent_codes)
        for spec in self.specs:
            if bound.get(spec.name) is None and spec.key not in droppable:
                raise InputError(f"missing input {spec.name!r}: {spec.describe()} (one sample) or "
                                 f"{spec.describe(batch=True)} (a batch){_derived_input(spec)}; this model takes "
                                 f"{self._signature()}"
                                 + (f", and may go without {sorted(droppable)} (modality dropout)" if droppable
                                    else ""))
        if all(bound.get(spec.name) is None for spec in self.specs if spec.key != "action"):
            raise InputError(f"no sensor input given; this model takes {self._signature()}")
        return bound

    def _tensor(self, spec: InputSpec, value: Any) -> Tensor:
        """One input as a batch tensor of the spec's dtype on the device; InputError names what is wrong."""
        if isinstance(value, Tensor):
            x = value.detach()
            kind, dtype_name = ("f" if x.is_floating_point() else "u" if x.dtype == torch.uint8 else "other",
                                str(x.dtype).removeprefix("torch."))
        else:
            try:
                x = np.asarray(value)
            except (TypeError, ValueError) as err:
                raise InputError(f"{spec.name} must be an array or tensor, got {type(value).__name__} "
                                 f"({err})") from None
            if (not isinstance(value, np.ndarray) and spec.dtype.kind == "u" and x.dtype.kind in "iu" and x.size
                    and 0 <= x.min() and x.max() <= np.iinfo(spec.dtype).max):
                x = x.astype(spec.dtype)  # a plain list of pixel values: what rgb.npy holds
            kind, dtype_name = x.dtype.kind, x.dtype.name
        expected = (f"{spec.name} must be {spec.describe()} (one sample) or {spec.describe(batch=True)} (a batch)"
                    f"{', channels last as rgb.npy' if len(spec.shape) == 3 else ''}")
        shape = tuple(x.shape)
        if shape[-len(spec.shape):] != spec.shape or len(shape) not in (len(spec.shape), len(spec.shape) + 1):
            raise InputError(f"{expected}; got shape {list(shape)}")
        if spec.dtype.kind == "u" and dtype_name != spec.dtype.name:
            hint = " (an image in [0, 1]: multiply by 255 and round)" if kind == "f" else ""
            raise InputError(f"{expected}, in {spec.unit}; got {dtype_name}{hint}")
        if spec.dtype.kind == "f" and kind != "f":
            raise InputError(f"{expected}, floating point in {spec.unit}; got {dtype_name}")
        if not isinstance(x, Tensor) and spec.dtype.kind == "f":
            x = x.astype(np.float32, copy=False)  # float16 exactly, float64 rounded to the nearest float32
        t = x if isinstance(x, Tensor) else torch.from_numpy(np.ascontiguousarray(x))
        if len(shape) == len(spec.shape):
            t = t.unsqueeze(0)
        if len(t) == 0:
            raise InputError(f"{spec.name} is an empty batch")
        t = t.to(self.device, torch.float32 if spec.dtype.kind == "f" else torch.uint8)
        if spec.dtype.kind == "f":
            self._check_values(spec, t)
        return t

    def _check_values(self, spec: InputSpec, x: Tensor) -> None:
        finite = torch.isfinite(x)
        if not bool(finite.all()):
            sample, channel = (int(i) for i in (~finite).nonzero()[0])
            raise InputError(f"{spec.name} is not finite: {x[sample, channel].item()} at "
                             f"{self._where(spec, sample, channel)}")
        if not self.check_units:
            return
        mean, std = self._affine[spec.key]
        z = ((x - mean) / std).abs().masked_fill(std <= MIN_STD * 1.001, 0.0)  # a floored std: no variance seen
        if bool((z > UNIT_CHECK_STD).any()):
            sample, channel = (int(i) for i in (z > UNIT_CHECK_STD).nonzero()[0])
            raise InputError(
                f"{spec.name} at {self._where(spec, sample, channel)} is {x[sample, channel].item():.4g}, "
                f"{z[sample, channel].item():.0f} std from the training mean ({mean[channel].item():.4g} ± "
                f"{std[channel].item():.3g}): {self._channel_unit(spec, channel)} "
                "(Predictor(check_units=False) predicts anyway)"
            )

    def _channel_unit(self, spec: InputSpec, channel: int) -> str:
        """One channel's unit in the robot's layout, in words: "q2 is in m", "velocity's j1_rate is in rad/s per
        step"."""
        names = self.layout.channel_names(spec.key)
        name = names[channel] if channel < len(names) else f"channel {channel}"
        modality = MODALITIES[spec.key]
        owner = "" if modality.kind == VECTOR and modality.source is None else f"{spec.name}'s "
        return f"{owner}{name} is in {unit_text(spec.key, self.layout, channel)}"

    def _where(self, spec: InputSpec, sample: int, channel: int) -> str:
        names = self.layout.channel_names(spec.key)
        label = f"channel {channel}" + (f" ({names[channel]})" if names and channel < len(names) else "")
        return f"sample {sample}, {label}"

    # --- prediction ----------------------------------------------------------------------------------------

    def tensors(self, *args: Any, **kwargs: Any) -> tuple[list[Tensor], bool]:
        """Check the inputs and turn them into the model's batch tensors.

        Args:
            *args: inputs in ``inputs`` order.
            **kwargs: inputs by name.

        Returns:
            (the batch tensors in ``inputs`` order, None for a droppable input left out; whether they were one
                sample).

        Raises:
            InputError: an input of the wrong name, shape, dtype or units, missing, or of another batch size.
        """
        bound = self._bind(args, kwargs)
        tensors, single = [], {}
        for spec in self.specs:
            value = bound.get(spec.name)
            if value is None:  # a droppable input left out
                tensors.append(None)
                continue
            tensors.append(self._tensor(spec, value))
            single[spec.name] = np.ndim(value) == len(spec.shape) if not isinstance(value, Tensor) \
                else value.dim() == len(spec.shape)
        if len(set(single.values())) > 1:
            one = [n for n, s in single.items() if s]
            many = [n for n, s in single.items() if not s]
            raise InputError(f"{', '.join(one)} {'is' if len(one) == 1 else 'are'} one sample but "
                             f"{', '.join(many)} {'is a batch' if len(many) == 1 else 'are batches'}: "
                             "give all or none a batch dim")
        sizes = {spec.name: len(t) for spec, t in zip(self.specs, tensors) if t is not None}
        if len(set(sizes.values())) > 1:
            raise InputError(f"the inputs' batch sizes differ: {', '.join(f'{n} {b}' for n, b in sizes.items())}")
        return tensors, next(iter(single.values()))

    def predict(self, *args: Any, **kwargs: Any) -> dict[str, Any]:
        """Predictions of s_t+1 in physical units and the latents: numpy in, numpy out; any torch tensor in, torch
        out (on ``device``). One sample in (no batch dim), one sample out.

        Types and precision: an input may be a numpy array, a torch tensor or a nested list. Every floating
        input is converted to float32, the model's precision, whatever it came in: float16 exactly, float64
        rounded to the nearest float32 (and a list of numbers as float64 first); an integer array where a
        float is expected is refused. ``rgb`` must be uint8 (a list of integers in 0..255 is converted to it;
        floats are refused, as an image in [0, 1] would be read as black).

        Args:
            *args: the inputs in ``inputs`` order.
            **kwargs: the inputs by name. An input the model was trained to go without (modality_dropout) may
                be None: the outputs then lack what needs it (next_proprio without proprio).

        Returns:
            Output name (``next_proprio``, ``next_force``, ... as in ``outputs``) -> its prediction.

        Raises:
            InputError: an input of the wrong name, shape, dtype or units, missing, or of another batch size.
        """
        tensors, single = self.tensors(*args, **kwargs)
        with torch.no_grad():
            outputs = self.graph.run({s.key: t for s, t in zip(self.specs, tensors) if t is not None})
        as_torch = any(isinstance(v, Tensor) for v in (*args, *kwargs.values()))
        result = {}
        for name, value in outputs.items():
            value = value[0] if single else value
            result[name] = value if as_torch else value.cpu().numpy()
        return result

    __call__ = predict
