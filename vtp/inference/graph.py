"""The predictor as one plain module of tensors, and its arguments: what ``vtp export`` traces.

``PredictorGraph`` takes the inputs in the units and dtypes the shards store them, standardises them with
the checkpoint's own statistics (vtp.data.normalization.Statistics.standardize_batch, the code that standardises
the training batches) and returns the outputs in physical units, named by vtp.core.modalities.output_names, each kept in
the range the robot's layout declares for its channels (vtp.model.cvae.physical_in_range).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from torch import Tensor, nn

from vtp.core.layout import Layout
from vtp.core.modalities import MODALITIES, output_names, unit_text
from vtp.data.normalization import Statistics
from vtp.model.cvae import physical_in_range
from vtp.model.trained import heads_of, physical_outputs


def argument_name(modality: str) -> str:
    return MODALITIES[modality].argument_name


@dataclass(frozen=True)
class InputSpec:
    """One argument of the predictor: its name, the batch key it fills, one sample's dtype and shape, and its
    unit in the robot's layout."""

    name: str
    key: str
    dtype: np.dtype
    shape: tuple[int, ...]
    unit: str

    def describe(self, batch: bool = False) -> str:
        dims = ", ".join(["B", *map(str, self.shape)] if batch else map(str, self.shape))
        return f"{self.dtype.name} [{dims}]"


def input_spec(key: str, layout: Layout) -> InputSpec:
    """The dtype and shape of one sample of batch key ``key`` of a robot of ``layout``, as the shards store it."""
    spec = MODALITIES[key]
    dtype = np.dtype(spec.dtype)  # a derived modality (velocity) in its source's dtype
    return InputSpec(argument_name(key), key, dtype, spec.shape(layout), unit_text(key, layout))


def input_specs(inputs: list[str], layout: Layout) -> list[InputSpec]:
    """The arguments of a model with input modalities ``inputs`` of a robot of ``layout``: one per modality, in
    order, then the action."""
    return [input_spec(m, layout) for m in [*inputs, "action"]]


class PredictorGraph(nn.Module):
    """The deterministic predictor as tensors in, tensors out: what ``vtp export`` traces.

    ``forward(*inputs)`` takes one batch per argument of ``input_names`` (the model's input modalities,
    then the action), in the dtypes the shards store, and returns one tensor per ``output_names``:
    each output modality's prediction in physical units (flow channels-last, as flow.npy), within the ranges the
    layout declares, then the mean encoded latent and the conditioned latent.
    """

    def __init__(self, module: nn.Module):
        super().__init__()
        self.cvae = module.model
        self.keys = [*module.model.inputs, "action"]
        self.input_names = [argument_name(k) for k in self.keys]
        self.outputs = list(module.model.outputs)
        self.output_names = output_names(self.outputs, heads_of(module.model))
        self.stats = module.stats  # the checkpoint's statistics, the very module (vtp.data.normalization)

    def normalization(self) -> Statistics:
        """The statistics the graph standardises and restores with (the checkpoint's)."""
        return self.stats

    def forward(self, *inputs: Tensor) -> tuple[Tensor, ...]:
        out = self.run(dict(zip(self.keys, inputs)))
        return tuple(out[name] for name in self.output_names)

    def run(self, inputs: dict[str, Tensor]) -> dict[str, Tensor]:
        """{output name: value} from {batch key: physical tensor}; a droppable input may be left out (modality
        dropout), and then an output predicted as its change is left out too."""
        physical = physical_outputs(self.cvae(self.stats.standardize_batch(dict(inputs)), sample=False), self.stats)
        return physical_in_range(physical, self.cvae.layout)
