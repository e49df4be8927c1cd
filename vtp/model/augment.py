"""Augmentation for training: random shifts of the camera image (DrQ, Kostrikov et al. 2020), and the
scene's mirror image (vtp.data.mirror).

With a few hundred training episodes, each a scene of its own, a CNN can recognise the scene and recall its
forces rather than read the finger's surroundings; shifting each image by a few pixels (replicate-padded,
then cropped back) keeps what is near the finger and breaks the recall of exact pixels.

The flow target is not shifted: it stays in the fixed camera's frame, where proprioception places the finger.
Shifting it with its image made training slower to fit the flow (docs/results/recipe, "Random image shifts").
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
import torch.nn.functional as F
from torch import Tensor

from vtp.core.layout import Layout
from vtp.core.modalities import BATCH_KEYS  # batch key -> its statistics
from vtp.data.mirror import check_keys, flip_signs, rule, signed
from vtp.data.normalization import Statistics


def random_shift(images: Tensor, pad: int, generator: torch.Generator | None = None) -> Tensor:
    """Each image of [N, C, H, W] (H == W) shifted by its own integer offset in [-pad, pad] on both axes."""
    if pad <= 0:
        return images
    n, _, h, w = images.shape
    if h != w:
        raise ValueError(f"random_shift needs square images, got {h}x{w}")
    padded = F.pad(images, (pad, pad, pad, pad), mode="replicate")
    size = h + 2 * pad
    eps = 1.0 / size
    line = torch.linspace(-1.0 + eps, 1.0 - eps, size, device=images.device, dtype=images.dtype)[:h]
    grid = torch.stack(torch.meshgrid(line, line, indexing="xy"), dim=-1).expand(n, h, w, 2)
    offset = torch.randint(0, 2 * pad + 1, (n, 1, 1, 2), device=images.device, generator=generator)
    return F.grid_sample(padded, grid + offset.to(images.dtype) * (2.0 / size), mode="nearest", padding_mode="zeros",
                         align_corners=False)


def mirror_batch(batch: Mapping[str, Tensor], norm: Statistics, probability: float, layout: Layout,
                 generator: torch.Generator | None = None) -> dict[str, Tensor]:
    """The batch of a robot of ``layout`` with each sample reflected across its plane of symmetry with ``probability``
    (vtp.data.mirror), in the standardised space the batches hold: images [N, C, H, W] flip their columns,
    signed channels are reflected in physical units and standardised again (their means need not be 0)."""
    check_keys(batch)
    signs = signed(layout)
    action = batch["action"]
    rows = torch.rand(len(action), device=action.device, generator=generator) < probability
    out = dict(batch)
    for key, x in batch.items():
        flipped = rule(key) in ("flip", "flip_flow")
        if key not in signs and not flipped:
            continue
        stats = BATCH_KEYS[key].stats
        if flipped:
            reflected, channel_signs = x.flip(-1), flip_signs(key)
            shape = (-1, 1, 1)
        else:
            reflected, channel_signs, shape = x, signs[key], (-1,)
        if channel_signs is not None:
            channel_signs = torch.as_tensor(channel_signs, device=x.device, dtype=x.dtype).view(shape)
            reflected = norm.standardize(stats, norm.destandardize(stats, reflected) * channel_signs)
        out[key] = torch.where(rows.view(-1, *[1] * (x.dim() - 1)), reflected, x)
    return out
