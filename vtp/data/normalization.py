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

from collections.abc import Mapping, Sequence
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
        """The statistics of a `vtp data` folder, read from its dataset.json: what its batches are standardised with.

        Args:
            root: the data folder (the one holding dataset.json).

        Returns:
            The statistics of its robot's modalities.
        """
        from vtp.data.dataset_layout import layout_of

        manifest = read_manifest(root)
        return cls(layout_of(manifest), manifest["stats"])

    @classmethod
    def identity(cls, layout: Layout) -> Statistics:
        """Zero mean and unit scale for every modality of ``layout`` that has statistics: the placeholder a model
        holds until the data's or a checkpoint's statistics are given.

        Args:
            layout: the robot's.

        Returns:
            The identity statistics.
        """
        return cls(layout)

    @property
    def mean(self) -> dict[str, Tensor]:
        """modality -> its mean buffer, for the modalities with statistics of their own."""
        return {m: getattr(self, f"mean_{m}") for m in self.modalities}

    @property
    def std(self) -> dict[str, Tensor]:
        """modality -> its std buffer (at least MIN_STD), for the modalities with statistics of their own."""
        return {m: getattr(self, f"std_{m}") for m in self.modalities}

    def is_identity(self) -> bool:
        """Whether no statistics were loaded (zero means, unit stds): a model whose data never gave it any.

        Returns:
            True where every mean is 0 and every std 1.
        """
        return all(bool((getattr(self, f"mean_{m}") == 0).all() and (getattr(self, f"std_{m}") == 1).all())
                   for m in self.modalities)

    def differs(self, other: Statistics) -> bool:
        """Whether ``other`` holds other modalities or other values than these: a model tried on data whose
        statistics are not those it was trained with.

        Args:
            other: the statistics to compare with.

        Returns:
            True where the modalities differ, or any mean or std differs beyond float tolerance.
        """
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
        """``modality``'s values in standardised units, by its spec's rule (its own statistics, another's std
        about zero, or a fixed scale).

        Args:
            modality: a name of vtp.core.modalities.MODALITIES.
            x: its values in stored units, after the camera's fixed /255 (see
                [`standardize_batch`][vtp.data.normalization.Statistics.standardize_batch]); an image's channel-first.

        Returns:
            The standardised values, of ``x``'s shape, dtype and device.
        """
        m, s = self._stats(modality, x)
        return (x - m) / s

    def destandardize(self, modality: str, x: Tensor) -> Tensor:
        """``modality``'s standardised values back in physical units: the inverse of
        [`standardize`][vtp.data.normalization.Statistics.standardize].

        Args:
            modality: a name of vtp.core.modalities.MODALITIES.
            x: its standardised values (a prediction, a batch's tensor); an image's channel-first.

        Returns:
            The values in physical units (the camera's in 0-1), of ``x``'s shape, dtype and device.
        """
        m, s = self._stats(modality, x)
        return x * s + m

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
        """The standard deviation in physical units of a prediction whose log-variance is in standardised units
        (the variance head's): the std scales it, the mean does not.

        Args:
            modality: the predicted modality.
            logvar: the log-variance in standardised units.

        Returns:
            The standard deviation in the modality's physical units, of ``logvar``'s shape.
        """
        _, s = self._stats(modality, logvar)
        return torch.exp(0.5 * logvar) * s

    def distance_m(self, x: Tensor) -> Tensor:
        """A distance head's standardised output as distances in m, never below 0 (a distance is not negative,
        whatever the head says).

        Args:
            x: the head's output, standardised by the distance's fixed scale.

        Returns:
            Distances in m, of ``x``'s shape.
        """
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


def standardize(batch: dict, stats: Statistics) -> dict:
    """A batch in stored dtypes -> standardised float32, as
    [`Statistics.standardize_batch`][vtp.data.normalization.Statistics.standardize_batch] makes it."""
    return stats.standardize_batch(batch)


def stored_key(key: str) -> str:
    """The key under which a standardised batch also carries batch key ``key`` as the shards hold it (force in N):
    what an analysis reads in physical units, exact, rather than standardised and restored."""
    return f"{key}_stored"


def collate_standardized(samples: list[dict], norm: Statistics, stored: Sequence[str] = ()) -> dict:
    """The collate of the analysis loaders: samples stacked, then standardised with ``norm``.

    Args:
        samples: the samples, in stored dtypes.
        norm: the statistics to standardise with.
        stored: batch keys whose stored values the batch also carries, under ``stored_key(key)``.

    Returns:
        The standardised batch.
    """
    batch = default_collate(samples)
    batch.update({stored_key(k): batch[k] for k in stored if k in batch})  # standardising replaces, never mutates
    return norm.standardize_batch(batch)
