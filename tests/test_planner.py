"""The Diffuser planner: guided sampling from the prior behind the act/plan interface."""

from __future__ import annotations

import numpy as np
import torch

from didi_cli.models.diffusion import DiffusionPrior, PriorConfig
from didi_cli.models.skills import Discriminator
from didi_cli.skills.config import PlannerConfig
from didi_cli.skills.planner import DiffuserPlanner

OBS, ACT, H, K = 5, 2, 8, 3


def planner(**settings: object) -> DiffuserPlanner:
    torch.manual_seed(0)
    # epsilon prediction: an untrained denoiser then passes its input through, so the
    # effect of guidance on the noisy segment shows in the plan
    config = PriorConfig(
        horizon=H, channels=8, dim_mults=(1, 2), diffusion_steps=10, predict="epsilon"
    )
    prior = DiffusionPrior(OBS, ACT, config)
    prior.normalizer.low.fill_(0.0)
    prior.normalizer.high.fill_(512.0)
    disc = Discriminator(OBS, H, K, 16)
    with torch.no_grad():  # a confident discriminator, so its gradient is not negligible
        last = disc.net[-1]
        assert isinstance(last, torch.nn.Linear)
        last.weight.mul_(20.0)
    return DiffuserPlanner(prior, disc, K, PlannerConfig.model_validate({"steps": 4, **settings}))


def test_plans_start_at_the_state_in_raw_units() -> None:
    p = planner(plans=4)
    obs = np.array([[100.0, 200.0, 300.0, 250.0, 1.0], [50.0, 60.0, 70.0, 80.0, 0.5]])
    plan = p.plan_batch(obs, 1)
    assert plan.shape == (2, H, OBS + ACT)
    np.testing.assert_allclose(plan[:, 0, :OBS], obs, rtol=1e-5, atol=1e-3)
    assert p.act(obs[0], skill=2).shape == (ACT,)


def test_guidance_raises_the_discriminator_score_of_the_plans() -> None:
    obs = np.full((6, OBS), 256.0)
    z = torch.eye(K)[2].expand(6, K)

    def score(scale: float) -> float:
        p = planner(plans=1, scale=scale, unguided_last=0)
        torch.manual_seed(1)
        plan = torch.as_tensor(p.plan_batch(obs, 2))
        return float(p._log_q(p.prior.normalizer.normalize(plan), z).mean())

    assert score(2.0) > score(0.0) + 0.05
