"""Per-dimension normalisation to [-1, 1], fitted on data and saved with the model."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import torch
from torch import nn


class Normalizer(nn.Module):
    """Min-max per feature: raw (…, D) <-> normalised (…, D) in [-1, 1].

    Constant features map to 0 and back to their constant. The bounds are buffers, so they
    travel in the state dict.
    """

    low: torch.Tensor
    high: torch.Tensor

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.register_buffer("low", -torch.ones(dim))
        self.register_buffer("high", torch.ones(dim))

    @classmethod
    def fit(
        cls, data: npt.NDArray[np.floating], spans: Sequence[tuple[int, int]] | None = None
    ) -> Normalizer:
        """The range of ``data``'s rows (of ``spans`` of them only: the training episodes'),
        read in place: a minimum and a maximum are exact in the data's own precision."""
        norm = cls(data.shape[-1])
        flat = data.reshape(-1, data.shape[-1])
        parts = [flat[a:b] for a, b in spans if b > a] if spans is not None else [flat]
        low = np.min([p.min(axis=0) for p in parts], axis=0)
        high = np.max([p.max(axis=0) for p in parts], axis=0)
        norm.low.copy_(torch.as_tensor(low, dtype=torch.float32))
        norm.high.copy_(torch.as_tensor(high, dtype=torch.float32))
        return norm

    def units(self) -> torch.Tensor:
        """(D,) raw units per normalised unit (0.5 for a constant feature)."""
        span = self.high - self.low
        return torch.where(span > 1e-8, span, torch.ones_like(span)) / 2

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - (self.low + self.high) / 2) / self.units()

    def normalize_leading(self, x: torch.Tensor) -> torch.Tensor:
        """Normalises the first x.shape[-1] features only: raw observations against the
        observation block of [observation, action] rows."""
        d = x.shape[-1]
        return (x - ((self.low + self.high) / 2)[:d]) / self.units()[:d]

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:
        """Raw values; a feature the data holds constant comes out as that constant: its
        unit is 0.5, so a model's small error there would be a raw drift the data never
        shows (Kitchen's parts that no episode moves)."""
        raw = x * self.units() + (self.low + self.high) / 2
        return torch.where(self.high - self.low <= 1e-8, self.low, raw)
