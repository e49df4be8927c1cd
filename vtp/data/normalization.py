"""Per-modality standardisation, read from a dataset's ``dataset.json``.

The data module hands the model standardised tensors; the model keeps the same statistics as buffers
so that it can report errors in physical units and so that a checkpoint carries them.
``next_proprio`` and ``next_force`` share the statistics of ``proprio`` and ``force``: a prediction
can be fed back as the next input without re-normalising.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from torch.utils.data import default_collate

from vtp.core.layout import Layout
from vtp.core.modalities import BATCH_KEYS
from vtp.core.schema import OBJECT_DISTANCE_CLIP
from vtp.data.integrity import read_manifest  # one-line errors naming the file

# the modalities with statistics, those every dataset has first: a robot may lack force, a camera or the flow
STAT_MODALITIES = ("proprio", "action", "force", "vision", "flow")
REQUIRED_STATS = ("proprio", "action")
IMAGE_MODALITIES = {"vision", "flow"}
MIN_STD = 1e-3  # links that never touch anything have zero force variance
# modalities scaled by another's statistics, centred at zero: velocity, a change of proprio, by proprio's std
SCALED_AS = {"velocity": "proprio"}
# modalities with a fixed scale, no statistics: each link's distance to the nearest box, 0..1 of its clip
FIXED_SCALES = {"distance": OBJECT_DISTANCE_CLIP}


def stat_shapes(layout: Layout) -> dict[str, int]:
    """modality -> the number of channels its statistics have, for the modalities of ``layout``."""
    dims = layout.dims
    return {k: dims[k] for k in STAT_MODALITIES if k in dims}


@dataclass
class Normalization:
    mean: dict[str, torch.Tensor]
    std: dict[str, torch.Tensor]

    @classmethod
    def from_stats(cls, stats: dict) -> Normalization:
        """The statistics dataset.json records (its ``stats``): proprio's and the action's, and those of force,
        vision and flow where the dataset holds them."""
        if missing := [k for k in REQUIRED_STATS if k not in stats]:
            raise KeyError(f"dataset statistics lack {missing}")
        held = [k for k in STAT_MODALITIES if k in stats]
        mean = {k: torch.tensor(stats[k]["mean"], dtype=torch.float32) for k in held}
        std = {k: torch.tensor(stats[k]["std"], dtype=torch.float32).clamp_min(MIN_STD) for k in held}
        return cls(mean, std)

    @classmethod
    def from_dataset(cls, root: str | Path) -> Normalization:
        return cls.from_stats(read_manifest(root)["stats"])

    @classmethod
    def identity(cls, layout: Layout) -> Normalization:
        """Zero mean and unit scale for every modality of ``layout`` that has statistics."""
        shapes = stat_shapes(layout)
        return cls({k: torch.zeros(n) for k, n in shapes.items()}, {k: torch.ones(n) for k, n in shapes.items()})

    def _stats(self, modality: str, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if modality in FIXED_SCALES:
            return x.new_zeros(()), x.new_full((), FIXED_SCALES[modality])
        if modality in SCALED_AS:
            s = self.std[SCALED_AS[modality]].to(x)
            return torch.zeros_like(s), s
        m, s = self.mean[modality].to(x), self.std[modality].to(x)
        if modality in IMAGE_MODALITIES:  # channel-first images [..., C, H, W]
            m, s = m.view(-1, 1, 1), s.view(-1, 1, 1)
        return m, s

    def normalize(self, modality: str, x: torch.Tensor) -> torch.Tensor:
        m, s = self._stats(modality, x)
        return (x - m) / s

    def denormalize(self, modality: str, x: torch.Tensor) -> torch.Tensor:
        m, s = self._stats(modality, x)
        return x * s + m

    def std_from_logvar(self, modality: str, logvar: torch.Tensor) -> torch.Tensor:
        """The standard deviation in physical units of a prediction whose log-variance is in standardised units."""
        _, s = self._stats(modality, logvar)
        return torch.exp(0.5 * logvar) * s

    def distance_m(self, x: torch.Tensor) -> torch.Tensor:
        """A distance head's standardised output as distances in m, never below 0."""
        return self.denormalize("distance", x).clamp_min(0.0)


def standardize(batch: dict, norm: Normalization) -> dict:
    """A batch in stored dtypes -> standardised float32, images channel-first; on the batch's device."""
    for key, (_, stat, image) in BATCH_KEYS.items():
        if key not in batch:
            continue
        x = batch[key].float()
        if stat == "vision":
            x = x / 255.0
        if image:  # channels-first view of channels-last memory: the layout the convolutions take as it is
            x = x.permute(0, 3, 1, 2)
            if stat == "flow":  # a target, which the metrics flatten: plain contiguous
                x = x.contiguous()
        batch[key] = norm.normalize(stat, x)
    return batch


def collate_standardized(samples: list[dict], norm: Normalization) -> dict:
    return standardize(default_collate(samples), norm)
