"""The dataset statistics, one object: how every modality is standardised and restored.

[`Statistics`][vtp.data.normalization.Statistics] is built once from ``dataset.json``'s ``stats`` (the training
split's per-channel mean and std) and used by everything that standardises or restores: the data module's batches,
the training module, the trained network (vtp.model.trained) and the Predictor's graph (vtp.inference.graph). It is
an ``nn.Module`` of buffers (``mean_{modality}``, ``std_{modality}``), so a checkpoint carries its statistics and
de-standardises its predictions on its own.

How each modality is standardised is its spec's (vtp.core.modalities.ModalitySpec): by its own per-channel
statistics (proprio, force, the camera image after its fixed /255), by another's std about zero (velocity, a change
of proprio, by proprio's), or by a fixed scale (each sensor's distance to the nearest object, over its clip).
``next_proprio`` and ``next_force`` share the statistics of ``proprio`` and ``force``: a prediction can be fed back
as the next input without re-standardising.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import torch
from torch import Tensor, nn
from torch.utils.data import default_collate

from vtp.core.layout import Layout
from vtp.core.modalities import BATCH_KEYS, IMAGE, SPECS
from vtp.data.integrity import read_manifest  # one-line errors naming the file

MIN_STD = 1e-3  # links that never touch anything have zero force variance


def stat_shapes(layout: Layout) -> dict[str, int]:
    """modality -> the number of channels its statistics have, for the modalities of ``layout`` that have their
    own (not borrowed, not a fixed scale), in the specs' order."""
    return {s.name: s.size(layout) for s in SPECS.values() if s.own_stats and s.held(layout)}


class Statistics(nn.Module):
    """The per-channel mean and std of a robot's modalities, as buffers, and the standardisation they define.

    Args:
        layout: the robot's: which modalities have statistics, and their channels.
        stats: dataset.json's ``stats`` (modality -> {"mean": [...], "std": [...]}); None: the identity (zero
            mean, unit std), which a checkpoint's state dict then fills.

    Raises:
        ValueError: statistics that lack a modality the layout holds, or of another shape than its channels.
    """

    def __init__(self, layout: Layout, stats: Mapping | None = None):
        super().__init__()
        shapes = stat_shapes(layout)
        self.modalities = list(shapes)
        if stats is not None and (missing := [m for m in shapes if m not in stats]):
            raise ValueError(f"the statistics lack {missing}, which the robot's data hold")
        for m, n in shapes.items():
            mean, std = (torch.zeros(n), torch.ones(n)) if stats is None else (
                torch.tensor(stats[m]["mean"], dtype=torch.float32),
                torch.tensor(stats[m]["std"], dtype=torch.float32).clamp_min(MIN_STD))
            for kind, value in (("mean", mean), ("std", std)):
                if value.shape != (n,):
                    raise ValueError(f"{kind} of {m!r} has shape {tuple(value.shape)}, expected ({n},)")
                self.register_buffer(f"{kind}_{m}", value)

    @classmethod
    def from_dataset(cls, root: str | Path) -> Statistics:
        """The statistics of a `vtp data` folder, read from its dataset.json."""
        from vtp.data.dataset_layout import layout_of

        manifest = read_manifest(root)
        return cls(layout_of(manifest), manifest["stats"])

    @classmethod
    def identity(cls, layout: Layout) -> Statistics:
        """Zero mean and unit scale for every modality of ``layout`` that has statistics."""
        return cls(layout)

    @property
    def mean(self) -> dict[str, Tensor]:
        """modality -> its mean buffer (assigning {modality: values} sets the buffers' values, on their device)."""
        return {m: getattr(self, f"mean_{m}") for m in self.modalities}

    @mean.setter
    def mean(self, values: Mapping[str, Tensor]) -> None:
        self._set("mean", values)

    @property
    def std(self) -> dict[str, Tensor]:
        """modality -> its std buffer (assigning {modality: values} sets the buffers' values, on their device)."""
        return {m: getattr(self, f"std_{m}") for m in self.modalities}

    @std.setter
    def std(self, values: Mapping[str, Tensor]) -> None:
        self._set("std", values)

    def _set(self, kind: str, values: Mapping[str, Tensor]) -> None:
        with torch.no_grad():
            for m, value in values.items():
                getattr(self, f"{kind}_{m}").copy_(torch.as_tensor(value))

    def is_identity(self) -> bool:
        """Whether no statistics were loaded (zero means, unit stds)."""
        return all(bool((getattr(self, f"mean_{m}") == 0).all() and (getattr(self, f"std_{m}") == 1).all())
                   for m in self.modalities)

    def differs(self, other: Statistics) -> bool:
        """Whether ``other`` holds other modalities or other values than these."""
        if other.modalities != self.modalities:
            return True
        return not all(torch.allclose(a.cpu(), b.cpu()) for a, b in zip(self.buffers(), other.buffers()))

    def for_layout(self, layout: Layout) -> Statistics:
        """These statistics for a robot of ``layout``: this object itself where they have its modalities (the case
        of a model and the data it is built from), else new ones of its modalities, each of these statistics'
        where they have it and the identity where not (a checkpoint's robot, whose state dict then fills them).

        Args:
            layout: the robot's.

        Returns:
            The statistics.
        """
        shapes = stat_shapes(layout)
        if self.modalities == list(shapes) and all(len(self.mean[m]) == n for m, n in shapes.items()):
            return self
        out = Statistics(layout)
        for m in (m for m in out.modalities if m in self.modalities and len(self.mean[m]) == shapes[m]):
            setattr(out, f"mean_{m}", self.mean[m].clone())
            setattr(out, f"std_{m}", self.std[m].clone())
        return out

    def _stats(self, modality: str, x: Tensor) -> tuple[Tensor, Tensor]:
        """(mean, std) that standardise ``modality``'s values ``x`` (its spec's rule), broadcastable to ``x``."""
        spec = SPECS[modality]
        if spec.fixed_scale is not None:
            return x.new_zeros(()), x.new_full((), spec.fixed_scale)
        if spec.zero_mean:
            s = getattr(self, f"std_{spec.stats_name}").to(x)
            return torch.zeros_like(s), s
        m, s = getattr(self, f"mean_{spec.stats_name}").to(x), getattr(self, f"std_{spec.stats_name}").to(x)
        if spec.kind == IMAGE:  # channel-first images [..., C, H, W]
            m, s = m.view(-1, 1, 1), s.view(-1, 1, 1)
        return m, s

    def standardize(self, modality: str, x: Tensor) -> Tensor:
        """``modality``'s values in standardised units (after its fixed scale, for the camera's /255: see
        [`standardize_batch`][vtp.data.normalization.Statistics.standardize_batch])."""
        m, s = self._stats(modality, x)
        return (x - m) / s

    def destandardize(self, modality: str, x: Tensor) -> Tensor:
        """``modality``'s standardised values back in physical units."""
        m, s = self._stats(modality, x)
        return x * s + m

    # the names the analysis tools call them by
    normalize = standardize
    denormalize = destandardize

    def affine(self, modality: str) -> tuple[Tensor, Tensor]:
        """(mean, std) of a vector modality in its stored units, as standardisation applies them: z = (x - mean) / std.

        Args:
            modality: a vector modality with statistics (its own or borrowed) or a fixed scale.

        Returns:
            Two tensors [channels] (a fixed scale's broadcast from one value).
        """
        spec = SPECS[modality]
        like = getattr(self, f"std_{spec.stats_name}") if spec.stats_name in self.modalities else torch.ones(1)
        m, s = self._stats(modality, like)
        return (m * spec.pixel_scale).expand_as(like), (s * spec.pixel_scale).expand_as(like)

    def std_from_logvar(self, modality: str, logvar: Tensor) -> Tensor:
        """The standard deviation in physical units of a prediction whose log-variance is in standardised units."""
        _, s = self._stats(modality, logvar)
        return torch.exp(0.5 * logvar) * s

    def distance_m(self, x: Tensor) -> Tensor:
        """A distance head's standardised output as distances in m, never below 0."""
        return self.destandardize("distance", x).clamp_min(0.0)

    def standardize_batch(self, batch: dict) -> dict:
        """A batch in stored dtypes -> standardised float32, images channel-first; on the batch's device.

        Args:
            batch: batch key -> tensor (keys of vtp.core.modalities.BATCH_KEYS; others are left as they are).

        Returns:
            ``batch``, its tensors replaced.
        """
        for key, (_, modality, image) in BATCH_KEYS.items():
            if key not in batch:
                continue
            spec = SPECS[modality]
            x = batch[key].float()
            if spec.pixel_scale != 1.0:
                x = x / spec.pixel_scale
            if image:  # channels-first view of channels-last memory: the layout the convolutions take as it is
                x = x.permute(0, 3, 1, 2)
                if spec.output:  # a target, which the metrics flatten: plain contiguous
                    x = x.contiguous()
            batch[key] = self.standardize(modality, x)
        return batch


Normalization = Statistics  # the name the analysis tools import


def standardize(batch: dict, stats: Statistics) -> dict:
    """A batch in stored dtypes -> standardised float32, as
    [`Statistics.standardize_batch`][vtp.data.normalization.Statistics.standardize_batch] makes it."""
    return stats.standardize_batch(batch)


def collate_standardized(samples: list[dict], norm: Statistics) -> dict:
    """The collate of the analysis loaders: samples stacked, then standardised with ``norm``."""
    return norm.standardize_batch(default_collate(samples))
