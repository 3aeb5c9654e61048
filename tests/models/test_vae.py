"""The trajectory VAE of the VAE-DI baselines."""

from __future__ import annotations

import pytest
import torch

from didi_cli.models.diffusion import PriorConfig
from didi_cli.models.vae import TrajectoryVAE

OBS, ACT, H = 3, 2, 8


def two_kinds(n: int) -> torch.Tensor:
    """Segments that rise or fall linearly from a random start: two behaviours."""
    start = torch.rand(n, 1, OBS + ACT) * 0.5
    slope = torch.where(torch.rand(n, 1, 1) < 0.5, 0.1, -0.1)
    return start + slope * torch.arange(H).float()[None, :, None]


def test_decoded_segments_start_at_the_given_state() -> None:
    vae = TrajectoryVAE(OBS, ACT, PriorConfig(horizon=H, latent_dim=4, vae_hidden=32))
    state = torch.rand(6, OBS)
    assert torch.equal(vae.sample(state)[:, 0, :OBS], state)
    x = two_kinds(6)
    assert torch.equal(vae.reconstruct(x)[:, 0, :OBS], x[:, 0, :OBS])


def test_training_learns_to_reconstruct_both_behaviours() -> None:
    torch.manual_seed(0)
    vae = TrajectoryVAE(OBS, ACT, PriorConfig(horizon=H, latent_dim=4, vae_hidden=64))
    opt = torch.optim.Adam(vae.parameters(), lr=1e-3)
    held_out = two_kinds(256)
    with torch.no_grad():
        before = float(((vae.reconstruct(held_out) - held_out) ** 2).mean())
    for _ in range(400):
        loss = vae.loss(two_kinds(64))
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        after = float(((vae.reconstruct(held_out) - held_out) ** 2).mean())
        rise = (held_out[:, -1] - held_out[:, 0]).mean(-1) > 0
        recon = vae.reconstruct(held_out)
        # the direction of each segment survives the bottleneck
        assert ((recon[:, -1] - recon[:, 0]).mean(-1) > 0).eq(rise).float().mean() > 0.95
    assert after < 0.1 * before


def test_kl_weight_scales_the_kl_term_of_the_loss() -> None:
    x = two_kinds(32)
    losses = []
    for weight in (0.0, 1.0, 2.0):
        torch.manual_seed(0)
        vae = TrajectoryVAE(OBS, ACT, PriorConfig(horizon=H, latent_dim=4, vae_hidden=32,
                                                  kl_weight=weight))  # fmt: skip
        torch.manual_seed(1)
        losses.append(float(vae.loss(x).detach()))
    kl = losses[1] - losses[0]
    assert kl > 0 and losses[2] - losses[0] == pytest.approx(2 * kl, rel=1e-4)
