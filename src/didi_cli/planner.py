"""Diffuser-style planning with the diffusion prior, behind the same act/plan interface.

Per call and per state: ``plans`` segments are sampled by DDIM with the state in-painted,
guided at each of the ``steps`` reverse steps by ``guide_steps`` gradient steps (scale
``scale``) on log q(z | x0_hat) of a skill discriminator, where x0_hat is the prior's
denoised estimate (so each guide step is a U-Net forward and backward pass); the last
``unguided_last`` steps are not guided (Janner et al. 2022). The plan the discriminator
rates highest for z is returned. This is what DIDI's single forward pass replaces.
"""

from __future__ import annotations

import numpy.typing as npt
import torch
import torch.nn.functional as F

from didi_cli.api import Array, Behaviour
from didi_cli.models.diffusion import DiffusionPrior
from didi_cli.models.skills import Discriminator
from didi_cli.store import Artifact, Store


class DiffuserPlanner(Behaviour):
    def __init__(
        self,
        prior: DiffusionPrior,
        discriminator: Discriminator,
        num_skills: int,
        *,
        steps: int = 20,
        plans: int = 64,
        guide_steps: int = 2,
        scale: float = 0.1,
        unguided_last: int = 2,
        device: str = "cpu",
    ) -> None:
        self.device = torch.device(device)
        self.prior = prior.to(self.device).eval().requires_grad_(False)
        self.disc = discriminator.to(self.device).eval().requires_grad_(False)
        self._num_skills = num_skills
        self.obs_dim, self.act_dim = prior.obs_dim, prior.act_dim
        self.horizon = prior.config.horizon
        self.steps, self.plans, self.guide_steps = steps, plans, guide_steps
        self.scale, self.unguided_last = scale, unguided_last

    @classmethod
    def from_skills(cls, store: Store, skills: Artifact, **settings: object) -> DiffuserPlanner:
        """The planner over a DIDI skills artifact's own prior, guided by its discriminator."""
        from didi_cli.train.didi import load_discriminator
        from didi_cli.train.prior import load_prior

        c = skills.manifest.config
        prior = load_prior(store.resolve(str(c["prior"])))
        return cls(prior, load_discriminator(skills), int(c["skills"]), **settings)  # type: ignore[arg-type]

    @property
    def num_skills(self) -> int:
        return self._num_skills

    def _log_q(self, x0: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return (F.log_softmax(self.disc(x0), dim=-1) * z).sum(-1)

    def plan_batch(self, obs: npt.ArrayLike, skill: int | npt.ArrayLike) -> Array:
        o = self.observations(obs)
        b, p, prior = o.shape[0], self.plans, self.prior
        z = self.skill_vectors(skill, b).repeat_interleave(p, dim=0)
        state = prior.normalizer.normalize_leading(o).repeat_interleave(p, dim=0)
        x = torch.randn(b * p, self.horizon, self.obs_dim + self.act_dim, device=self.device)
        levels = torch.linspace(prior.num_steps - 1, 0, self.steps + 1).round().long()
        for k in range(self.steps):
            n = torch.full((b * p,), int(levels[k]), device=self.device)
            if k < self.steps - self.unguided_last:
                for _ in range(self.guide_steps):
                    x = x.detach().requires_grad_(True)
                    (grad,) = torch.autograd.grad(
                        self._log_q(prior.predict_x0(x, n, state), z).sum(), x
                    )
                    x = (x + self.scale * grad).detach()
            with torch.no_grad():
                x, x0 = prior.ddim_step(x, n, torch.full_like(n, int(levels[k + 1])), state)
        with torch.no_grad():  # x0: the last step's clean estimate, state in-painted
            best = self._log_q(x0, z).reshape(b, p).argmax(dim=1)
            chosen = x0.reshape(b, p, *x0.shape[1:])[torch.arange(b), best]
            return prior.normalizer.unnormalize(chosen).cpu().numpy()
