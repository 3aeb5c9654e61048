"""A trajectory VAE over segments: the prior of the VAE-DI baselines.

The encoder reads a whole normalised segment (B, H, D); the decoder maps a latent v and
the segment's start state to a segment with that state in-painted, so a sample from
N(0, I) is a segment from a given state, as the diffusion prior's samples are. Both are
MLPs over the flattened segment: the baseline's prior should be a plain VAE, not a
second U-Net.
"""

from __future__ import annotations

import torch
from torch import nn

from didi_cli.models.diffusion import PriorConfig
from didi_cli.models.nets import mlp
from didi_cli.models.normalizer import Normalizer


class TrajectoryVAE(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, config: PriorConfig) -> None:
        super().__init__()
        self.obs_dim, self.act_dim, self.config = obs_dim, act_dim, config
        self.horizon, dim = config.horizon, obs_dim + act_dim
        hidden, latent = config.vae_hidden, config.latent_dim
        self.encoder = mlp(self.horizon * dim, hidden, 2 * latent, layers=3)
        self.decoder = mlp(latent + obs_dim, hidden, self.horizon * dim, layers=3)
        self.normalizer = Normalizer(dim)

    def encode(self, segment: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, H, D) -> the posterior's mean and log-variance, (B, latent) each."""
        mean, logvar = self.encoder(segment.flatten(1)).chunk(2, dim=-1)
        return mean, logvar.clamp(-10.0, 5.0)

    def decode(self, v: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """Latents (B, latent) and normalised states (B, obs_dim) -> segments (B, H, D)."""
        out = self.decoder(torch.cat([v, state], dim=-1)).reshape(v.shape[0], self.horizon, -1)
        first = torch.cat([state, out[:, 0, self.obs_dim :]], dim=-1)[:, None]
        return torch.cat([first, out[:, 1:]], dim=1)

    def loss(self, x0: torch.Tensor) -> torch.Tensor:
        """Negative ELBO per element: reconstruction MSE + kl_weight * KL / (H * D)."""
        mean, logvar = self.encode(x0)
        v = mean + (0.5 * logvar).exp() * torch.randn_like(mean)
        recon = self.decode(v, x0[:, 0, : self.obs_dim])
        mask = torch.ones_like(x0)
        mask[:, 0, : self.obs_dim] = 0  # the given state, as in the diffusion loss
        mse = ((recon - x0) ** 2 * mask).sum() / mask.sum()
        kl = 0.5 * (mean**2 + logvar.exp() - 1 - logvar).sum(-1).mean()
        return mse + self.config.kl_weight * kl / x0[0].numel()

    def reconstruct(self, segment: torch.Tensor) -> torch.Tensor:
        """decoder(encoder(segment)) at the posterior mean, from the segment's own start."""
        mean, _ = self.encode(segment)
        return self.decode(mean, segment[:, 0, : self.obs_dim])

    @torch.no_grad()
    def sample(self, state: torch.Tensor, steps: int | None = None) -> torch.Tensor:
        """Segments (B, H, D) decoded from v ~ N(0, I) at normalised states (B, obs_dim)."""
        v = torch.randn(state.shape[0], self.config.latent_dim, device=state.device)
        return self.decode(v, state)
