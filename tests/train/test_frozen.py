"""The frozen helper models: each fits what it can learn, freezes, and its held-out R^2
can say "bad fit"."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch

from didi_cli.models.skills import RewardModel
from didi_cli.train.frozen import fit_inverse_dynamics, fit_reward

OBS, ACT, H = 5, 2, 8


def test_reward_fit_learns_a_learnable_reward_and_freezes_it() -> None:
    torch.manual_seed(0)
    segments = torch.randn(2000, H, OBS + ACT)
    targets = segments[:, :, OBS:].mean(dim=(1, 2))  # the mean action: R can read it

    class Batches:
        def __len__(self) -> int:
            return len(segments)

        def take(self, idx: torch.Tensor) -> torch.Tensor:
            return segments[idx]

    reward = RewardModel(H, OBS, ACT, 64)
    fit = fit_reward(reward, Batches(), targets, steps=300, seed=0)  # type: ignore[arg-type]
    assert fit["reward_model/heldout_r2"] > 0.9
    assert not any(p.requires_grad for p in reward.parameters())
    untrained = fit_reward(RewardModel(H, OBS, ACT, 64), Batches(), targets, steps=0, seed=0)  # type: ignore[arg-type]
    assert untrained["reward_model/heldout_r2"] < 0.5  # the measure can say "bad fit"


def _point_mass_view(episodes: int = 40, length: int = 30) -> SimpleNamespace:
    """Episodes of s_{t+1} = s_t + a_t with one action per episode (plus jitter)."""
    import numpy as np

    from didi_cli.data.episodes import from_episode_list

    rng = np.random.default_rng(0)
    obs, act = [], []
    for _ in range(episodes):
        a = rng.uniform(-1, 1, (length, 2)) * 0.05 + rng.uniform(-1, 1, 2)
        obs.append(np.cumsum(np.vstack([rng.uniform(-5, 5, (1, 2)), a[:-1]]), axis=0))
        act.append(a)
    return SimpleNamespace(
        episodes=from_episode_list(obs, act, source="test"),
        train_ids=np.arange(episodes - 8),
        val_ids=np.arange(episodes - 8, episodes),
    )


def test_inverse_dynamics_learns_the_action_that_reaches_a_later_state() -> None:
    import numpy as np

    from didi_cli.data.episodes import from_episode_list
    from didi_cli.errors import UsageError
    from didi_cli.models.normalizer import Normalizer
    from didi_cli.models.skills import InverseDynamics

    torch.manual_seed(0)
    view = _point_mass_view()
    rows = np.concatenate([view.episodes.observations, view.episodes.actions], axis=1)
    norm = Normalizer.fit(rows)
    idm = InverseDynamics(2, 2, lookahead=4)
    fit = fit_inverse_dynamics(idm, view, norm, steps=600, seed=0)  # type: ignore[arg-type]
    assert fit["inverse_dynamics/heldout_r2"] > 0.9
    assert not any(p.requires_grad for p in idm.parameters())
    untrained = fit_inverse_dynamics(
        InverseDynamics(2, 2, lookahead=4),
        view,
        norm,
        steps=1,
        seed=0,  # type: ignore[arg-type]
    )
    assert untrained["inverse_dynamics/heldout_r2"] < 0.5  # the measure can say "bad fit"
    one_step = [np.zeros((1, 2))] * 3
    short = SimpleNamespace(
        episodes=from_episode_list(one_step, one_step, source="test"),
        train_ids=np.arange(2),
        val_ids=np.arange(2, 3),
    )
    with pytest.raises(UsageError, match="two steps"):
        fit_inverse_dynamics(InverseDynamics(2, 2, lookahead=4), short, norm, 10, 0)  # type: ignore[arg-type]
