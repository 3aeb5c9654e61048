"""Diffuser-style planning with the diffusion prior, behind the same act/plan interface.

Per call and per state: ``plans`` segments are sampled by DDIM with the state in-painted,
guided at each of the ``steps`` reverse steps by ``guide_steps`` gradient steps (scale
``scale``) on log q(z | x0_hat) of a skill discriminator, where x0_hat is the prior's
denoised estimate (so each guide step is a U-Net forward and backward pass); the last
``unguided_last`` steps are not guided (Janner et al. 2022). With ``reward_weight`` the
guide adds that times the reward model's R(x0) (value guidance, as Diffuser's). The plan
the guide rates highest is returned. This is what DIDI's single forward pass replaces.

The skills it plans for are a DIDI skills artifact's: its discriminator is the guide
(``didi train-skills --set method=diffuser --set guide=skills/NAME`` publishes a planner
artifact that holds a copy of it; ``didi_cli.skills.load_planner`` rebuilds it).
"""

from __future__ import annotations

import numpy.typing as npt
import torch
import torch.nn.functional as F

from didi_cli.errors import UsageError
from didi_cli.models.diffusion import DiffusionPrior
from didi_cli.models.skills import Discriminator, InverseDynamics, RewardModel
from didi_cli.skills.behaviour import Array, Behaviour
from didi_cli.skills.config import PlannerConfig


def require_reward(config: PlannerConfig, has_reward: bool, guide: str) -> None:
    """Reward guidance needs the guide's reward model."""
    if config.reward_weight > 0 and not has_reward:
        raise UsageError(
            f"planner.reward_weight > 0, but {guide} has no reward model",
            hint="guide with skills trained with --set reward_weight=W (W > 0)",
        )


class DiffuserPlanner(Behaviour):
    def __init__(
        self,
        prior: DiffusionPrior,
        discriminator: Discriminator,
        num_skills: int,
        config: PlannerConfig | None = None,
        *,
        reward: RewardModel | None = None,
        executor: InverseDynamics | None = None,
        device: str = "cpu",
    ) -> None:
        self.device = torch.device(device)
        self.executor = executor.to(self.device) if executor is not None else None
        self.prior = prior.to(self.device).eval().requires_grad_(False)
        self.disc = discriminator.to(self.device).eval().requires_grad_(False)
        self._num_skills = num_skills
        self.obs_dim, self.act_dim = prior.obs_dim, prior.act_dim
        self.horizon = prior.config.horizon
        self.config = config or PlannerConfig()
        self.reward = None
        if self.config.reward_weight > 0:
            require_reward(self.config, reward is not None, "the guide")
            assert reward is not None
            self.reward = reward.to(self.device).eval().requires_grad_(False)

    @property
    def num_skills(self) -> int:
        return self._num_skills

    def _log_q(self, x0: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """The guide: log q(z | x0), plus the weighted reward where asked."""
        score = (F.log_softmax(self.disc(x0), dim=-1) * z).sum(-1)
        if self.reward is not None:
            score = score + self.config.reward_weight * self.reward(x0)
        return score

    def plan_batch(
        self, obs: npt.ArrayLike, skill: int | npt.ArrayLike, past: npt.ArrayLike | None = None
    ) -> Array:
        o = self.observations(obs)  # a planner reads the current state alone
        c, prior = self.config, self.prior
        b, p = o.shape[0], c.plans
        z = self.skill_vectors(skill, b).repeat_interleave(p, dim=0)
        state = prior.normalizer.normalize_leading(o).repeat_interleave(p, dim=0)
        x = prior.pure_noise(state)
        levels = torch.linspace(prior.num_steps - 1, 0, c.steps + 1).round().long()
        for k in range(c.steps):
            n = torch.full((b * p,), int(levels[k]), device=self.device)
            if k < c.steps - c.unguided_last:
                for _ in range(c.guide_steps):
                    x = x.detach().requires_grad_(True)
                    (grad,) = torch.autograd.grad(
                        self._log_q(prior.predict_x0(x, n, state), z).sum(), x
                    )
                    x = (x + c.scale * grad).detach()
            with torch.no_grad():
                x, x0 = prior.ddim_step(x, n, torch.full_like(n, int(levels[k + 1])), state)
        with torch.no_grad():  # x0: the last step's clean estimate, state in-painted
            best = self._log_q(x0, z).reshape(b, p).argmax(dim=1)
            chosen = x0.reshape(b, p, *x0.shape[1:])[torch.arange(b), best]
            if self.executor is not None:  # the guide's executor, as its skills act
                chosen = self.executor.execute(chosen)
            return prior.normalizer.unnormalize(chosen).cpu().numpy()
