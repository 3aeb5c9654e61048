"""The shared network core: a temporal U-Net over segments, an MLP, embeddings.

Segments cross these modules as (B, H, D): batch, horizon, features per step.
"""

from __future__ import annotations

import itertools
import math
from typing import cast

import torch
from torch import nn


class SinusoidalEmbedding(nn.Module):
    """(B,) diffusion step -> (B, dim) sinusoidal features."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, n: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(
            -math.log(10000.0) * torch.arange(half, device=n.device) / max(half - 1, 1)
        )
        args = n.float()[:, None] * freqs[None, :]
        return torch.cat([args.sin(), args.cos()], dim=-1)


class Mish(nn.Module):
    """x * tanh(softplus(x)), as ``nn.Mish``, for the U-Nets' convolution blocks. On a CPU
    where nothing is trained (the prior's samples, large batches) the same values from one
    exponential, tanh(softplus(x)) = n / (n + 2) with n = e^x (e^x + 2), which beats
    torch's CPU kernel from about 8,192 elements on (benchmarks/mish.py); torch's own
    kernel elsewhere: where autograd records (its backward), on small tensors (acting at
    batch 1, where the five operations' overhead dominates) and on accelerators (one fused
    kernel there). Above x = 20 the ratio is 1 in float32, so the exponential is of
    min(x, 20)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        recorded = x.requires_grad and torch.is_grad_enabled()
        if recorded or x.numel() < 8192 or x.device.type != "cpu":
            return nn.functional.mish(x)
        n = x.clamp(max=20.0).exp_()
        n.mul_(n + 2.0)  # in place: one temporary at a time beside the output
        return n.div_(n + 2.0).mul_(x)


def mlp(in_dim: int, hidden: int, out_dim: int, *, layers: int = 2) -> nn.Sequential:
    """A Mish MLP with ``layers`` hidden layers."""
    modules: list[nn.Module] = []
    width = in_dim
    for _ in range(layers):
        modules += [nn.Linear(width, hidden), nn.Mish()]
        width = hidden
    modules.append(nn.Linear(width, out_dim))
    return nn.Sequential(*modules)


class _ConvBlock(nn.Sequential):
    def __init__(self, cin: int, cout: int, kernel: int) -> None:
        super().__init__(
            nn.Conv1d(cin, cout, kernel, padding=kernel // 2),
            nn.GroupNorm(_groups(cout), cout),
            Mish(),
        )


def _groups(channels: int) -> int:
    return math.gcd(8, channels)


class _ResBlock(nn.Module):
    """Two conv blocks with the conditioning embedding added in between."""

    def __init__(self, cin: int, cout: int, cond_dim: int, kernel: int) -> None:
        super().__init__()
        self.first = _ConvBlock(cin, cout, kernel)
        self.second = _ConvBlock(cout, cout, kernel)
        self.cond = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, cout))
        self.skip: nn.Module = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        h = self.first(x) + self.cond(cond)[:, :, None]
        return self.second(h) + self.skip(x)


class _Upsample(nn.Sequential):
    """Doubles the horizon by repeating each step, then mixes neighbours with a conv.

    A stride-2 transposed convolution here leaves a period-2 checkerboard in the output
    (measured: lag-1 correlation of second differences -0.9 in distilled segments), which
    the skill policy, whose input has no temporal detail to hide it, passes straight on.
    """

    def __init__(self, channels: int) -> None:
        super().__init__(
            nn.Upsample(scale_factor=2, mode="nearest"), nn.Conv1d(channels, channels, 3, padding=1)
        )


def unet_problem(
    channels: int, dim_mults: tuple[int, ...], horizon: int | None = None
) -> str | None:
    """What makes a U-Net of these settings impossible to build or run, or None."""
    if not dim_mults or any(m < 1 for m in dim_mults):
        return f"dim_mults must be one or more positive integers, got {list(dim_mults)}"
    if channels < 2 or channels % 2:
        return f"channels must be an even number of at least 2, got {channels}"
    factor = 2 ** (len(dim_mults) - 1)
    if horizon is not None and horizon % factor:
        fits = [h for h in range(factor, 4 * factor + 1, factor)]
        return (
            f"horizon {horizon} does not halve {len(dim_mults) - 1} times for dim_mults "
            f"{list(dim_mults)}: use a multiple of {factor} ({', '.join(map(str, fits))}, ...) "
            "or fewer dim_mults"
        )
    return None


class TemporalUNet(nn.Module):
    """A 1-D U-Net over the horizon, conditioned on one embedding vector per sample.

    x: (B, H, in_dim), cond: (B, cond_dim) -> (B, H, out_dim). H must be divisible by
    2 ** (len(dim_mults) - 1).
    """

    def __init__(
        self,
        *,
        in_dim: int,
        out_dim: int,
        cond_dim: int,
        horizon: int,
        channels: int = 32,
        dim_mults: tuple[int, ...] = (1, 2, 4),
        kernel: int = 5,
    ) -> None:
        super().__init__()
        problem = unet_problem(channels, dim_mults, horizon)
        if problem:
            raise ValueError(problem)
        widths = [in_dim, *(channels * m for m in dim_mults)]
        pairs = list(itertools.pairwise(widths))
        self.down = nn.ModuleList()
        for i, (cin, cout) in enumerate(pairs):
            last = i == len(pairs) - 1
            self.down.append(
                nn.ModuleList(
                    [
                        _ResBlock(cin, cout, cond_dim, kernel),
                        _ResBlock(cout, cout, cond_dim, kernel),
                        nn.Conv1d(cout, cout, 3, stride=2, padding=1)
                        if not last
                        else nn.Identity(),
                    ]
                )
            )
        mid = widths[-1]
        self.mid = nn.ModuleList(
            [_ResBlock(mid, mid, cond_dim, kernel), _ResBlock(mid, mid, cond_dim, kernel)]
        )
        self.up = nn.ModuleList()
        for cin, cout in reversed(pairs[1:]):
            self.up.append(
                nn.ModuleList(
                    [
                        _ResBlock(cout * 2, cin, cond_dim, kernel),
                        _ResBlock(cin, cin, cond_dim, kernel),
                        _Upsample(cin),
                    ]
                )
            )
        self.final = nn.Sequential(
            _ConvBlock(widths[1], widths[1], kernel), nn.Conv1d(widths[1], out_dim, 1)
        )

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        h = x.transpose(1, 2)
        skips = []  # the finest level's skip goes unused, as in Diffuser's U-Net
        # each level is [residual block, residual block, resampling]
        for level in cast(list[nn.ModuleList], self.down):
            h = level[1](level[0](h, cond), cond)
            skips.append(h)
            h = level[2](h)
        for block in self.mid:
            h = block(h, cond)
        for level in cast(list[nn.ModuleList], self.up):
            h = level[2](level[1](level[0](torch.cat([h, skips.pop()], dim=1), cond), cond))
        return self.final(h).transpose(1, 2)
