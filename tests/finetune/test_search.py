"""Fitting z alone to demonstrations, the policy frozen."""

import numpy as np
import torch

from didi_cli.finetune.search import FinetuneConfig, fit_z, search_trials
from didi_cli.models.skills import SkillPolicy


def test_fit_starts_at_the_nearest_skill_and_recovers_the_blend_that_made_the_windows() -> None:
    torch.manual_seed(0)
    policy = SkillPolicy(3, 2, num_skills=3, horizon=8, channels=8, dim_mults=(1, 2)).eval()
    targets = torch.tensor([[0.62, 0.38, 0.0], [0.0, 0.0, 1.0]])  # a blend, and a skill
    with torch.no_grad():
        windows = [policy(torch.randn(64, 3), z.expand(64, -1)) for z in targets]
    start = fit_z(policy, windows, FinetuneConfig(mode="il", fit_steps=1))
    assert start.argmax(axis=1).tolist() == [0, 2]
    z = fit_z(policy, windows, FinetuneConfig(mode="il", fit_steps=300, batch_size=32))
    assert np.abs(z - targets.numpy()).max() < 0.06, z
    assert all(p.requires_grad for p in policy.parameters())  # the policy is handed back


def test_the_rl_search_tries_the_skills_then_noisy_skills() -> None:
    rng = np.random.default_rng(0)
    firsts = [search_trials(e, 3, 5, 0.5, rng) for e in range(3)]
    assert all(np.array_equal(t, np.tile(np.eye(3)[e], (5, 1))) for e, t in enumerate(firsts))
    later = search_trials(3, 3, 4000, 0.5, rng)
    nearest = np.eye(3)[later.argmax(axis=1)]
    spread = (later - nearest).std()
    assert 0.4 < spread < 0.6  # about the noise asked for, around the skills
    assert np.bincount(later.argmax(axis=1), minlength=3).min() > 1000  # every skill
    assert np.array_equal(search_trials(3, 3, 4, 0.0, rng).sum(axis=1), np.ones(4))
