from __future__ import annotations

import pytest
import torch

from didi_cli.models.nets import Mish, TemporalUNet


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


def test_mish_is_torchs_on_every_path() -> None:
    mish = Mish()
    torch.manual_seed(0)
    large = torch.randn(64, 32, 32) * 10  # the one-exponential path: not recorded, large
    extremes = torch.tensor([-1e4, -100.0, -30.0, -5.0, 0.0, 5.0, 19.9, 20.1, 30.0, 1e4])
    large.view(-1)[: len(extremes)] = extremes
    with torch.no_grad():
        torch.testing.assert_close(mish(large), torch.nn.functional.mish(large))
        small = torch.randn(7, 5)  # torch's kernel
        assert torch.equal(mish(small), torch.nn.functional.mish(small))
    recorded = large.clone().requires_grad_(True)  # torch's kernel and its backward
    mish(recorded).sum().backward()
    expected = large.clone().requires_grad_(True)
    torch.nn.functional.mish(expected).sum().backward()
    assert recorded.grad is not None and torch.equal(recorded.grad, expected.grad)
