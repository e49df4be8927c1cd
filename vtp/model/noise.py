"""Training noise keyed by the sample: the same draws whatever the batch a sample lands in, or the process.

By default the latent sample (z = mu + eps sigma) and modality dropout draw from torch's global generator, so
a sample's noise depends on its place in the batch, and a DDP rank, whose generator was seeded as every other
rank's, draws for its half of the batch what one process draws for the first half. With ``keyed_noise`` the
module draws each sample's noise from its (episode, step), the global step and the run's seed through a
counter-based hash: a 2-process fit with half the batch per rank then computes what a 1-process fit does
(tests/training/test_ddp.py), and a sample's noise no longer depends on the batch size.

The hash is lowbias32 (Chris Wellons' integer hash), in int64 arithmetic that never overflows (each 32-bit
product is formed from 16-bit halves), then Box-Muller for normals: the same bits on every device and platform.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import torch
from torch import Tensor

MASK32 = 0xFFFFFFFF


def _mul32(x: Tensor, c: int) -> Tensor:
    """(x * c) mod 2^32 for x in [0, 2^32), without int64 overflow."""
    lo, hi = c & 0xFFFF, c >> 16
    return (x * lo + (((x * hi) & 0xFFFF) << 16)) & MASK32


def hash32(x: Tensor) -> Tensor:
    """lowbias32 of int64 values in [0, 2^32)."""
    x = x ^ (x >> 16)
    x = _mul32(x, 0x7FEB352D)
    x = x ^ (x >> 15)
    x = _mul32(x, 0x846CA68B)
    return x ^ (x >> 16)


def sample_keys(episode: Tensor, step: Tensor, global_step: int, seed: int, salt: int) -> Tensor:
    """int64 [B] in [0, 2^32): one key per sample, from its (episode, step), the global step, the seed and a
    ``salt`` that tells the uses apart (the latent sample, each input's dropout)."""
    h = hash32(torch.full_like(episode, (seed ^ (salt * 0x9E3779B9)) & MASK32, dtype=torch.long))
    for part in (episode.long() & MASK32, step.long() & MASK32, torch.full_like(h, global_step & MASK32)):
        h = hash32(h ^ part)
    return h


def keyed_uniform(keys: Tensor, n: int) -> Tensor:
    """float64 [B, n] in (0, 1): the ``n`` uniforms of each key."""
    counters = torch.arange(n, device=keys.device, dtype=torch.long)
    bits = hash32(keys[:, None] ^ hash32(counters + 1)[None, :])
    return (bits.double() + 0.5) / 2**32


def keyed_normal(keys: Tensor, n: int, dtype: torch.dtype = torch.float32) -> Tensor:
    """[B, n] standard normals, ``n`` per key (Box-Muller on pairs of keyed uniforms)."""
    u = keyed_uniform(keys, 2 * n)
    radius = torch.sqrt(-2.0 * torch.log(u[:, :n]))
    return (radius * torch.cos(2 * math.pi * u[:, n:])).to(dtype)


class TrainingNoise:
    """A training step's draws: the modality dropout's uniforms and the latent sample's eps, keyed by each sample
    (``keyed``) or from torch's global generator."""

    def __init__(self, keyed: bool, latent_dim: int):
        self.keyed, self.latent_dim = keyed, latent_dim

    def _keys(self, batch: Mapping[str, Tensor], global_step: int, salt: int) -> Tensor:
        if "episode" not in batch or "step" not in batch:
            raise KeyError(f"keyed_noise draws from each sample's episode and step, which this batch lacks: "
                           f"{sorted(batch)}")
        return sample_keys(batch["episode"], batch["step"], global_step, torch.initial_seed(), salt)

    def uniform(self, batch: Mapping[str, Tensor], n: int, salt: int, global_step: int, device) -> Tensor:
        """[n] uniforms in (0, 1)."""
        if not self.keyed:
            return torch.rand(n, device=device)
        return keyed_uniform(self._keys(batch, global_step, salt).cpu(), 1)[:, 0].to(device)

    def latent(self, batch: Mapping[str, Tensor], global_step: int, device) -> Tensor | None:
        """The latent sample's eps [B, latent_dim]; None: the model draws it from torch's generator."""
        if not self.keyed:
            return None
        return keyed_normal(self._keys(batch, global_step, 0).cpu(), self.latent_dim).to(device)
