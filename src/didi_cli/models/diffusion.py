"""The diffusion prior over segments: DDPM training, state in-painting, DDIM denoising.

Segments are normalised (B, H, D) tensors with D = obs_dim + act_dim, rows
[observation, action]. The current state is in-painted into the first observation slot
of every noisy and every denoised segment (Diffuser-style conditioning).

``condition = "offsets"`` diffuses the states as offsets from the given state,
y = x - anchor(s) with anchor(s) the state in every row's state columns (0 in the action
columns), and gives the denoiser s through its conditioning vector as well. A
convolutional denoiser that sees s in row 0 only (``"inpaint"``, the default) has to copy
it to every other row, and a block nobody touches drifts in its samples; as an offset
"stays put" is 0. Every method takes and returns segments as they are (x), so callers do
not see which form a prior uses.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, Literal

import torch
from pydantic import Field, model_validator
from torch import nn

from didi_cli.config import COMPILE_HELP, PRECISION_HELP, Config, Precision
from didi_cli.models.nets import SinusoidalEmbedding, TemporalUNet, unet_problem
from didi_cli.models.normalizer import Normalizer


class PriorConfig(Config):
    """Hyperparameters of ``didi train-prior`` (``--set`` keys).

    ``model = "vae"`` trains the trajectory VAE of the VAE-DI baselines instead of the
    DDPM; it reads horizon, latent_dim, vae_hidden, kl_weight and the optimiser keys.
    ``condition = "offsets"`` also gives the denoiser the state through its conditioning
    vector: a convolutional denoiser that sees the state in row 0 only must copy it to
    every row, and a block nobody touches drifts in its samples.
    """

    model: Literal["diffusion", "vae"] = Field(
        default="diffusion", description="diffusion (DDPM), or vae (the VAE-DI baselines' prior)"
    )
    horizon: int = Field(default=32, gt=1, description="segment length H in steps")
    channels: int = Field(default=32, gt=0, description="denoiser U-Net base width")
    dim_mults: tuple[int, ...] = Field(
        default=(1, 2, 4), description="denoiser U-Net width multiplier per level"
    )
    diffusion_steps: int = Field(default=100, gt=1, description="noise levels of the schedule")
    predict: Literal["x0", "epsilon"] = Field(
        default="x0", description="what the denoiser predicts: the clean segment or the noise"
    )
    condition: Literal["inpaint", "offsets"] = Field(
        default="inpaint",
        description="state in-painted into row 0, or states diffused as offsets from it",
    )
    ema_decay: float = Field(
        default=0.995, ge=0.0, lt=1.0, description="decay of the weights' moving average"
    )
    batch_size: int = Field(default=128, gt=0, description="segments per step")
    learning_rate: float = Field(default=1e-3, gt=0.0, description="Adam rate")
    steps: int = Field(default=3000, gt=0, description="training steps")
    val_fraction: float = Field(
        default=0.1, ge=0.0, lt=1.0, description="share of episodes held out for validation"
    )
    val_every: int = Field(default=500, gt=0, description="steps between validations")
    checkpoint_every: int = Field(default=500, gt=0, description="steps between checkpoints")
    precision: Precision = Field(default="auto", description=PRECISION_HELP)
    compile: bool = Field(default=False, description=COMPILE_HELP)
    sample_steps: int = Field(
        default=20, gt=0, description="DDIM steps per sample (at most diffusion_steps)"
    )
    latent_dim: int = Field(default=16, gt=0, description="vae: latent size")
    vae_hidden: int = Field(default=512, gt=0, description="vae: hidden width")
    kl_weight: float = Field(default=0.05, ge=0.0, description="vae: weight of the KL term")
    seed: int = Field(default=0, description="random seed (also of the validation split)")

    # settings that can run but make no sense are refused; a record of a trained artifact
    # loads whatever it holds
    sense_checked: ClassVar[bool] = True

    @model_validator(mode="before")
    @classmethod
    def _default_sample_steps(cls, data: Any) -> Any:
        # the default number of DDIM steps is at most the number of diffusion steps
        if isinstance(data, dict) and "sample_steps" not in data:
            steps = data.get("diffusion_steps")
            if isinstance(steps, int) and 1 < steps < 20:
                return {**data, "sample_steps": steps}
        return data

    @model_validator(mode="after")
    def _buildable(self) -> PriorConfig:
        if self.model == "diffusion":
            problem = unet_problem(self.channels, self.dim_mults, self.horizon)
            if problem:
                raise ValueError(problem)
        return self

    @model_validator(mode="after")
    def _sensible(self) -> PriorConfig:
        if (
            self.sense_checked
            and self.model == "diffusion"
            and self.sample_steps > self.diffusion_steps
        ):
            raise ValueError(
                f"sample_steps ({self.sample_steps}) cannot exceed diffusion_steps "
                f"({self.diffusion_steps})"
            )
        return self


def cosine_alphas_cumprod(steps: int, s: float = 0.008) -> torch.Tensor:
    """abar_n for n = 0..steps-1 (Nichol & Dhariwal 2021), betas clipped at 0.999."""
    t = torch.linspace(0, steps, steps + 1, dtype=torch.float64) / steps
    f = torch.cos((t + s) / (1 + s) * math.pi / 2) ** 2
    betas = (1 - f[1:] / f[:-1]).clamp(max=0.999)
    return torch.cumprod(1 - betas, dim=0).float()


class DiffusionPrior(nn.Module):
    alphas_cumprod: torch.Tensor

    def __init__(self, obs_dim: int, act_dim: int, config: PriorConfig) -> None:
        super().__init__()
        self.obs_dim, self.act_dim, self.config = obs_dim, act_dim, config
        dim = obs_dim + act_dim
        emb = config.channels
        self.time_embedding = nn.Sequential(
            SinusoidalEmbedding(emb), nn.Linear(emb, emb * 4), nn.Mish(), nn.Linear(emb * 4, emb)
        )
        self.denoiser = TemporalUNet(
            in_dim=dim,
            out_dim=dim,
            cond_dim=emb,
            horizon=config.horizon,
            channels=config.channels,
            dim_mults=config.dim_mults,
        )
        self.state_embedding = (
            nn.Sequential(nn.Linear(obs_dim, emb * 4), nn.Mish(), nn.Linear(emb * 4, emb))
            if config.condition == "offsets"
            else None
        )
        self.normalizer = Normalizer(dim)
        self.register_buffer("alphas_cumprod", cosine_alphas_cumprod(config.diffusion_steps))

    @property
    def num_steps(self) -> int:
        return int(self.alphas_cumprod.shape[0])

    def inpaint(self, x: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """x: (B, H, D), state: (B, obs_dim) normalised -> x with row 0's state replaced."""
        x = x.clone()
        x[:, 0, : self.obs_dim] = state
        return x

    def _abar(self, n: torch.Tensor) -> torch.Tensor:
        return self.alphas_cumprod[n][:, None, None]

    def anchor(self, state: torch.Tensor) -> torch.Tensor:
        """(B, obs_dim) -> (B, 1, D): what the diffusion variable is measured from (offsets:
        the state in the state columns; inpaint: 0)."""
        out = state.new_zeros(state.shape[0], 1, self.obs_dim + self.act_dim)
        if self.config.condition == "offsets":
            out[:, 0, : self.obs_dim] = state
        return out

    def pure_noise(self, state: torch.Tensor) -> torch.Tensor:
        """A segment at the last noise level for normalised states (B, obs_dim)."""
        shape = (state.shape[0], self.config.horizon, self.obs_dim + self.act_dim)
        return self.anchor(state) + torch.randn(shape, device=state.device)

    def _cond(self, n: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        cond = self.time_embedding(n)
        if self.state_embedding is not None:
            cond = cond + self.state_embedding(state)
        return cond

    def q_sample(self, x0: torch.Tensor, n: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """Noised segment at levels n; x0's row 0 holds its state (the anchor)."""
        abar, anchor = self._abar(n), self.anchor(x0[:, 0, : self.obs_dim])
        return anchor + abar.sqrt() * (x0 - anchor) + (1 - abar).sqrt() * noise

    def predict_x0(self, x_n: torch.Tensor, n: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """The denoised segment for noisy x_n at per-sample levels n (B,), state in-painted."""
        anchor = self.anchor(state)
        y_n = self.inpaint(x_n, state) - anchor
        out = self.denoiser(y_n, self._cond(n, state))
        if self.config.predict == "epsilon":
            abar = self._abar(n)
            out = (y_n - (1 - abar).sqrt() * out) / abar.sqrt()
        return self.inpaint(anchor + out, state)

    def loss(self, x0: torch.Tensor) -> torch.Tensor:
        """DDPM loss on clean normalised segments (B, H, D); the in-painted slot is excluded."""
        n = torch.randint(0, self.num_steps, (x0.shape[0],), device=x0.device)
        noise = torch.randn_like(x0)
        state = x0[:, 0, : self.obs_dim]
        anchor = self.anchor(state)
        y_n = self.inpaint(self.q_sample(x0, n, noise), state) - anchor
        out = self.denoiser(y_n, self._cond(n, state))
        x0 = x0 - anchor  # the x0 target as the denoiser writes it
        target = x0 if self.config.predict == "x0" else noise
        mask = torch.ones_like(x0)
        mask[:, 0, : self.obs_dim] = 0
        return ((out - target) ** 2 * mask).sum() / mask.sum()

    def ddim_step(
        self, x: torch.Tensor, n: torch.Tensor, nxt: torch.Tensor, state: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One deterministic DDIM step from levels n to nxt (both (B,)): (x at nxt, x0 estimate).

        The x0 estimate is clamped to the normalised range and has the state in-painted.
        """
        x0 = self.predict_x0(x, n, state).clamp(-1, 1)
        anchor = self.anchor(state)
        abar, abar_next = self._abar(n), self._abar(nxt)
        eps = (x - anchor - abar.sqrt() * (x0 - anchor)) / (1 - abar).sqrt().clamp(min=1e-6)
        x_next = anchor + abar_next.sqrt() * (x0 - anchor) + (1 - abar_next).sqrt() * eps
        return x_next, self.inpaint(x0, state)

    def denoise(
        self, x_n: torch.Tensor, n: torch.Tensor, state: torch.Tensor, steps: int
    ) -> torch.Tensor:
        """Deterministic DDIM from per-sample levels n (B,) down to a clean segment."""
        x = x_n
        n_float = n.float()
        for k in range(steps):
            level = torch.round(n_float * (1 - k / steps)).long()
            nxt = torch.round(n_float * (1 - (k + 1) / steps)).long()
            x, x0 = self.ddim_step(x, level, nxt, state)
            if k == steps - 1:
                return x0
        return self.inpaint(x, state)

    @torch.no_grad()
    def sample(self, state: torch.Tensor, steps: int | None = None) -> torch.Tensor:
        """Segments (B, H, D) from pure noise for normalised states (B, obs_dim)."""
        x = self.pure_noise(state)
        n = torch.full((state.shape[0],), self.num_steps - 1, device=state.device)
        return self.denoise(x, n, state, steps or self.config.sample_steps)
