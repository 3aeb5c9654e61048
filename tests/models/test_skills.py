"""The skill policy's history input and the mixture imitation."""

from __future__ import annotations

import torch

from didi_cli.models.skills import MixturePolicy, SkillPolicy
from helpers import random_throughout


def test_the_policy_reads_the_observations_before_the_state_only_with_history() -> None:
    torch.manual_seed(0)
    policy = SkillPolicy(3, 2, num_skills=2, horizon=8, channels=8, dim_mults=(1, 2), history=2)
    random_throughout(policy)  # a fresh policy's output layer is zero: it writes no past
    state, z = torch.zeros(4, 3), torch.eye(2)[[0, 1, 0, 1]]
    still = policy(state, z)  # no past: as at an episode's start
    assert torch.equal(still, policy(state, z, state[:, None, :]))
    moving = policy(state, z, state[:, None, :] - 0.5)
    assert not torch.allclose(still, moving)
    plain = SkillPolicy(3, 2, num_skills=2, horizon=8, channels=8, dim_mults=(1, 2))
    assert plain.history_embedding is None


def _two_ways(n: int) -> torch.Tensor:
    """Segments (n, 8, 3) from the state 0: the first coordinate walks to +1 or to -1 (half
    each), the action column says which way."""
    way = torch.where(torch.arange(n) % 2 == 0, 1.0, -1.0)[:, None]
    ramp = torch.linspace(0, 1, 8)[None, :]
    seg = torch.zeros(n, 8, 3)
    seg[:, :, 0] = way * ramp
    seg[:, :, 2] = way
    return seg


def test_a_mixture_keeps_both_ways_where_one_regressed_segment_averages_them() -> None:
    torch.manual_seed(0)
    policy = MixturePolicy(2, 1, modes=2, horizon=8, hidden=64, history=1)
    opt = torch.optim.Adam(policy.parameters(), lr=3e-3)
    data = _two_ways(256)
    for _ in range(400):
        loss = policy.nll(data[:, 0, :2], None, data)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        segments, logits = policy.all_modes(torch.zeros(1, 2))
        chosen = policy.likeliest(torch.zeros(1, 2))
    ends = sorted(float(v) for v in segments[0, :, -1, 0])
    assert ends[0] < -0.8 and ends[1] > 0.8  # one mode per way, not their mean 0
    assert torch.softmax(logits, -1).min() > 0.3  # both about as likely
    assert abs(float(chosen[0, -1, 0])) > 0.8  # what acts follows one way
    assert torch.equal(chosen[0, 0, :2], torch.zeros(2))  # row 0's state is the given one
