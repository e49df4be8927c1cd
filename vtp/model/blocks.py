"""Building blocks of the perception model: an MLP, a strided-conv encoder/decoder pair for 64x64 images, and
an inference copy of a model with packed linear layers (`inference_copy`, for the planner's rollouts)."""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator, Sequence
from copy import deepcopy

import torch
from torch import Tensor, nn

from vtp.core.image_size import image_size_problem


def mlp(in_dim: int, hidden_dim: int, out_dim: int, depth: int = 2) -> nn.Sequential:
    """`depth` hidden layers of Linear + LayerNorm + SiLU, then a linear output layer (depth=0: one Linear).

    LayerNorm keeps the signal alive through the chain encoder -> fusion -> conditioning -> decoder
    (4 MLPs in series): without it the deeper configurations start training markedly slower.
    """
    dims = [in_dim] + [hidden_dim] * depth
    layers: list[nn.Module] = []
    for a, b in zip(dims[:-1], dims[1:]):
        layers += [nn.Linear(a, b), nn.LayerNorm(b), nn.SiLU()]
    layers.append(nn.Linear(dims[-1], out_dim))
    return nn.Sequential(*layers)


def _norm(channels: int) -> nn.GroupNorm:
    # GroupNorm rather than BatchNorm: train and eval behave the same, whatever the batch size
    return nn.GroupNorm(math.gcd(8, channels), channels)


def _final_size(image_size: int, n_layers: int) -> int:
    if (problem := image_size_problem(image_size, n_layers)) is not None:
        raise ValueError(problem)
    return image_size // 2**n_layers


class ConvEncoder(nn.Module):
    """[B, C, H, W] image -> [B, out_dim] code; each conv halves the resolution (64 -> 4 with 4 layers)."""

    def __init__(
        self, in_channels: int, out_dim: int, channels: Sequence[int] = (32, 64, 128, 256), image_size: int = 64
    ):
        super().__init__()
        size = _final_size(image_size, len(channels))
        layers: list[nn.Module] = []
        for a, b in zip([in_channels, *channels[:-1]], channels):
            layers += [nn.Conv2d(a, b, 4, stride=2, padding=1), _norm(b), nn.SiLU()]
        self.convs = nn.Sequential(*layers)
        self.head = nn.Linear(channels[-1] * size * size, out_dim)
        self.set_channels_last(True)

    def set_channels_last(self, on: bool) -> ConvEncoder:
        """Channels-last (NHWC) weights and activations: oneDNN's fast layout, and the layout images are
        stored in, so the data module's HWC -> CHW permute needs no copy.
        Off for forward-mode autodiff, which GroupNorm does not support in that layout."""
        self.channels_last = on
        self.convs.to(memory_format=torch.channels_last if on else torch.contiguous_format)
        return self

    @contextlib.contextmanager
    def channels_first(self) -> Iterator[ConvEncoder]:
        """Within: the plain NCHW layout (for forward-mode autodiff); after: the layout it had."""
        was = self.channels_last
        self.set_channels_last(False)
        try:
            yield self
        finally:
            self.set_channels_last(was)

    def forward(self, x: Tensor) -> Tensor:
        x = x.contiguous(memory_format=torch.channels_last if self.channels_last else torch.contiguous_format)
        return self.head(self.convs(x).flatten(1))


class ConvDecoder(nn.Module):
    """[B, in_dim] vector -> [B, out_channels, H, W] image; the mirror of ConvEncoder, linear output."""

    def __init__(
        self, in_dim: int, out_channels: int, channels: Sequence[int] = (32, 64, 128, 256), image_size: int = 64
    ):
        super().__init__()
        size = _final_size(image_size, len(channels))
        rev = list(channels)[::-1]
        self.stem = nn.Sequential(nn.Linear(in_dim, rev[0] * size * size), nn.SiLU(),
                                  nn.Unflatten(1, (rev[0], size, size)))
        layers: list[nn.Module] = []
        for a, b in zip(rev[:-1], rev[1:]):
            layers += [nn.ConvTranspose2d(a, b, 4, stride=2, padding=1), _norm(b), nn.SiLU()]
        layers.append(nn.ConvTranspose2d(rev[-1], out_channels, 4, stride=2, padding=1))
        self.deconvs = nn.Sequential(*layers)

    def forward(self, z: Tensor) -> Tensor:
        return self.deconvs(self.stem(z))


class PackedLinear(nn.Module):
    """An inference copy of an ``nn.Linear`` that stores its weight transposed, [in, out]: ``x @ W.T`` from W
    stored [out, in] is several times slower on the CPU at the planner's shapes (32-128 rows, 512 -> 64:
    docs/results/control/planning_time), and a
    planner multiplies by the same weights thousands of times a second (benchmarks/bench_control.py)."""

    def __init__(self, linear: nn.Linear):
        super().__init__()
        self.register_buffer("weight_t", linear.weight.detach().t().contiguous())
        self.register_buffer("bias", None if linear.bias is None else linear.bias.detach().clone())

    def forward(self, x: Tensor) -> Tensor:
        if x.dim() == 2 and self.bias is not None:
            return torch.addmm(self.bias, x, self.weight_t)
        out = x @ self.weight_t
        return out if self.bias is None else out + self.bias


def inference_copy(module: nn.Module) -> nn.Module:
    """A copy of ``module`` in eval mode, with every ``nn.Linear`` a ``PackedLinear``: the same function
    (to float rounding), for inference only (it has no parameters to train)."""
    copy = deepcopy(module).eval()
    for parent in list(copy.modules()):
        for name, child in parent.named_children():
            if isinstance(child, nn.Linear):
                setattr(parent, name, PackedLinear(child))
    return copy.requires_grad_(False)
