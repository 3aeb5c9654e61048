"""Tuning z alone, the policy frozen: fitting it to demonstrations, searching schedules."""

import numpy as np
import torch

from didi_cli.finetune.search import (
    FinetuneConfig,
    fit_z,
    pieces,
    schedule,
    search_trials,
    split_pieces,
)
from didi_cli.models.skills import SkillPolicy
from helpers import random_throughout


def test_fit_starts_at_the_nearest_skill_and_recovers_the_blend_that_made_the_windows() -> None:
    torch.manual_seed(0)
    policy = SkillPolicy(3, 2, num_skills=3, horizon=8, channels=8, dim_mults=(1, 2))
    policy = random_throughout(policy).eval()
    targets = torch.tensor([[0.62, 0.38, 0.0], [0.0, 0.0, 1.0]])  # a blend, and a skill
    with torch.no_grad():
        windows = [policy(torch.randn(64, 3), z.expand(64, -1)) for z in targets]
    start = fit_z(policy, windows, FinetuneConfig(mode="il"))  # no descent: the best skill
    assert np.array_equal(start, np.eye(3, dtype=np.float32)[[0, 2]])
    z = fit_z(policy, windows, FinetuneConfig(mode="il", z_fit_steps=300, batch_size=32))
    assert np.abs(z - targets.numpy()).max() < 0.06, z
    assert all(p.requires_grad for p in policy.parameters())  # the policy is handed back


def test_the_rl_search_tries_the_skills_then_schedules_of_noisy_skills() -> None:
    rng = np.random.default_rng(0)
    firsts = [search_trials(e, 3, 5, 4, 0.5, rng) for e in range(3)]
    assert all(np.array_equal(t, np.tile(np.eye(3)[e], (5, 4, 1))) for e, t in enumerate(firsts))
    later = search_trials(3, 3, 4000, 4, 0.5, rng)
    picked = later.argmax(axis=2)
    spread = (later - np.eye(3)[picked]).std()
    assert 0.4 < spread < 0.6  # about the noise asked for, around the skills
    assert np.bincount(picked.ravel(), minlength=3).min() > 4000  # every skill
    assert (picked != picked[:, :1]).any(axis=1).mean() > 0.9  # the pieces change skill
    clean = search_trials(3, 3, 4, 2, 0.0, rng)
    assert np.array_equal(clean.sum(axis=2), np.ones((4, 2)))


def test_a_schedule_holds_each_piece_for_z_every_steps_then_the_last() -> None:
    z = np.arange(2 * 3 * 2, dtype=np.float32).reshape(2, 3, 2)  # 2 episodes, 3 pieces
    follow = schedule(z, FinetuneConfig(z_every=10))
    assert callable(follow)
    assert np.array_equal(follow(0), z[:, 0]) and np.array_equal(follow(9), z[:, 0])
    assert np.array_equal(follow(10), z[:, 1]) and np.array_equal(follow(500), z[:, 2])
    one = schedule(z[:, :1], FinetuneConfig(z_every=0))
    assert isinstance(one, np.ndarray) and np.array_equal(one, z[:, 0])
    assert pieces(FinetuneConfig(z_every=40), "didi/PushT-v0") == 8  # 300 steps
    assert pieces(FinetuneConfig(z_every=0), "didi/PushT-v0") == 1


def test_demonstration_windows_are_pooled_per_piece_and_an_ended_one_holds_its_last() -> None:
    short, long = torch.arange(25.0), torch.arange(100.0, 150.0)  # window i: start step i
    got = split_pieces([short, long], 4, 20)
    assert got[0].tolist() == list(range(20)) + list(range(100, 120))
    assert got[1].tolist() == list(range(20, 25)) + list(range(120, 140))
    assert got[2].tolist() == [24.0, *range(140, 150)]
    assert got[3].tolist() == [24.0, 149.0]
    assert split_pieces([short, long], 1, 20)[0].tolist() == torch.cat([short, long]).tolist()
