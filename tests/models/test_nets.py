from __future__ import annotations

import pytest
import torch

from didi_cli.models.nets import TemporalUNet


def test_unet_maps_segments_to_segments_and_uses_the_condition() -> None:
    torch.manual_seed(0)
    net = TemporalUNet(in_dim=7, out_dim=3, cond_dim=8, horizon=16, channels=8, dim_mults=(1, 2, 4))
    x = torch.randn(5, 16, 7)
    out = net(x, torch.zeros(5, 8))
    assert out.shape == (5, 16, 3)
    assert not torch.allclose(out, net(x, torch.ones(5, 8)))


def test_unet_rejects_a_horizon_it_cannot_halve() -> None:
    with pytest.raises(ValueError, match="use a multiple of 4"):
        TemporalUNet(in_dim=2, out_dim=2, cond_dim=4, horizon=10, channels=8, dim_mults=(1, 2, 4))
