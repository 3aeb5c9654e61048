"""The DIDI objective's prior targets, on tiny untrained networks."""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any, Literal

import pytest
import torch

from didi_cli.models.diffusion import DiffusionPrior, PriorConfig
from didi_cli.models.skills import Discriminator, RewardModel, SkillPolicy
from didi_cli.skills.config import SkillConfig
from didi_cli.train import didi
from didi_cli.train.didi import DIDIObjective, draw_distinct, match, medoids, skills_alike

OBS, ACT, H = 5, 2, 8


Condition = Literal["inpaint", "offsets"]


def objective(condition: Condition = "inpaint", **settings: object) -> DIDIObjective:
    torch.manual_seed(0)
    tiny = PriorConfig(
        horizon=H, channels=8, dim_mults=(1, 2), diffusion_steps=10, condition=condition
    )
    prior = DiffusionPrior(OBS, ACT, tiny).requires_grad_(False)
    config = SkillConfig.model_validate(
        # each skill's own nearest sample unless a test asks for the matched bank
        {"skills": 3, "channels": 8, "dim_mults": (1, 2), "bank_match": "nearest", **settings}
    )
    policy = SkillPolicy(OBS, ACT, num_skills=3, horizon=H, channels=8, dim_mults=(1, 2))
    disc = Discriminator(OBS, H, 3, 16)
    starts = torch.rand(20, OBS) * 2 - 1
    return DIDIObjective(prior, policy, disc, None, starts, starts[:6], None, config)


@pytest.mark.parametrize("condition", ["inpaint", "offsets"])
def test_nearest_sample_bank_is_drawn_once_per_seed_from_the_given_starts(
    condition: Condition,
) -> None:
    settings = {"prior_target": "nearest-sample", "bank_states": 4, "bank_samples": 3}
    first, again = objective(condition, **settings), objective(condition, **settings)
    assert first.bank is not None and first.bank.shape == (4, 3, H, OBS + ACT)
    torch.testing.assert_close(first.bank, again.bank)
    torch.testing.assert_close(first.starts, again.starts)
    # every bank sample starts from its own start state, which comes from the pool
    torch.testing.assert_close(first.bank[:, :, 0, :OBS], first.starts[:, None].expand(4, 3, OBS))
    assert first.val_bank is not None and first.val_bank.shape[:2] == (6, 3)
    # samples differ: the bank holds several behaviours per state, not one repeated
    assert (first.bank[:, 0] - first.bank[:, 1]).abs().max() > 1e-3


@pytest.mark.parametrize("n", [5, 30, 10_000])
def test_bank_states_are_distinct_draws_from_the_whole_pool(
    n: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(didi, "PERMUTED", 20)  # pools above 20 drawn without a permutation
    torch.manual_seed(0)
    picked = draw_distinct(n, 16, torch.device("cpu"))
    assert len(picked) == min(n, 16) and len(picked.unique()) == len(picked)
    assert picked.min() >= 0 and picked.max() < n
    torch.manual_seed(0)
    torch.testing.assert_close(draw_distinct(n, 16, torch.device("cpu")), picked)  # seeded
    torch.manual_seed(1)
    many = torch.cat([draw_distinct(n, 16, torch.device("cpu")) for _ in range(200)])
    # no part of the pool favoured: every state drawn, near equally often
    counts = torch.bincount(many, minlength=n).float()
    if n <= 30:
        assert (counts > 0).all() and counts.max() / counts.min() < 2.5
    else:
        assert abs(many.float().mean().item() / n - 0.5) < 0.03


def test_nearest_sample_target_is_the_closest_bank_sample() -> None:
    obj = objective(prior_target="nearest-sample", bank_states=4, bank_samples=3)
    assert obj.bank is not None
    bank = obj.bank
    pick = torch.tensor([2, 0, 1, 2])
    segment = bank[torch.arange(4), pick] + 0.01 * torch.randn(4, H, OBS + ACT)
    target, moved = obj.prior_target(segment, obj.starts, bank)
    torch.testing.assert_close(target, bank[torch.arange(4), pick])
    torch.testing.assert_close(moved, torch.zeros(4))  # no matching: nothing moved


def test_a_rewarded_target_trades_nearness_for_reward() -> None:
    obj = objective(prior_target="nearest-sample", bank_states=4, bank_samples=3, reward_weight=1.0)
    assert obj.bank is not None
    bank = obj.bank
    segment = bank[:, 0] + 0.01 * torch.randn(4, H, OBS + ACT)  # nearest: sample 0
    far = ((bank - segment[:, None]) ** 2).mean(dim=(2, 3))
    rewards = torch.zeros(4, 3)
    rewards[:, 2] = far[:, 2] + 0.5  # sample 2 pays more than it is further away
    target, _ = obj.prior_target(segment, obj.starts, bank, rewards)
    torch.testing.assert_close(target, bank[:, 2])
    rewards[:, 2] = far[:, 2] - 0.5  # not enough: the nearest still wins
    target, _ = obj.prior_target(segment, obj.starts, bank, rewards)
    torch.testing.assert_close(target, bank[:, 0])


def test_a_claimed_target_trades_nearness_for_the_skills_claim() -> None:
    obj = objective(prior_target="nearest-sample", bank_states=4, bank_samples=3, disc_target=1.0)
    assert obj.bank is not None
    bank = obj.bank
    segment = bank[:, 0] + 0.01 * torch.randn(4, H, OBS + ACT)  # nearest: sample 0
    z = torch.tensor([1, 1, 2, 0])
    far = ((bank - segment[:, None]) ** 2).mean(dim=(2, 3))

    class Claims(torch.nn.Module):  # sample 2 belongs to skill 1, everything else is even
        def forward(self, flat: torch.Tensor, noise: float = 0.0) -> torch.Tensor:
            logits = torch.zeros(flat.shape[0], 3)
            which = (flat[:, None] - bank.flatten(0, 1)[None]).abs().sum(dim=(2, 3)).argmin(1)
            logits[which % 3 == 2, 1] = float(far.max()) * 10 + 10
            return logits

    obj.disc = Claims()
    target, _ = obj.prior_target(segment, obj.starts, bank, None, z)
    torch.testing.assert_close(target[:2], bank[:2, 2])  # skill 1 takes its far sample
    torch.testing.assert_close(target[2:], bank[2:, 0])  # the others keep the nearest
    plain, _ = obj.prior_target(segment, obj.starts, bank)  # no z: nearness alone
    torch.testing.assert_close(plain, bank[:, 0])


def test_prior_warmup_ramps_the_prior_weight_by_the_step_it_is_told() -> None:
    obj = objective(prior_target="one-step", prior_weight=10.0, prior_warmup=4)
    used: list[float] = []
    losses = obj._losses

    def spy(*args: object) -> object:
        used.append(float(args[-1]))  # type: ignore[arg-type]
        return losses(*args)  # type: ignore[arg-type]

    obj._losses = spy  # type: ignore[method-assign]
    for t in (0, 1, 2, 3, 7, 1):  # by t, not by calls: a resumed run carries on its ramp
        obj.step(t)
    assert used == [2.5, 5.0, 7.5, 10.0, 10.0, 5.0]


@pytest.mark.parametrize("via", ["target", "gradient"])
def test_the_reward_acts_through_the_target_or_through_its_gradient(via: str) -> None:
    obj = objective(prior_target="nearest-sample", bank_states=4, bank_samples=3,
                    reward_weight=2.0, reward_via=via)  # fmt: skip
    obj.reward = RewardModel(H, OBS, ACT, 16)
    assert obj.bank is not None
    state, z = obj.starts[:4], torch.tensor([0, 1, 2, 0])
    bank_reward = torch.zeros(4, 3)
    torch.manual_seed(1)
    total, parts, _ = obj._losses(state, z, obj.bank, bank_reward, 1.0)
    without = parts["loss/prior_reg"] - obj.config.diversity_weight * parts["objective/diversity"]
    shift = float((without - total).detach())  # what the reward took off the loss
    expected = 2.0 * float(parts["objective/reward"].detach()) if via == "gradient" else 0.0
    assert shift == pytest.approx(expected, abs=1e-5)


def test_cosine_schedule_sets_the_policys_rate_by_the_step_it_is_told() -> None:
    obj = objective(prior_target="one-step", lr_schedule="cosine", steps=4, learning_rate=0.1)
    rates = []
    for t in (0, 2, 3, 1):  # by t, not by calls: a resumed run carries on its schedule
        obj.step(t)
        rates.append(obj.policy_opt.param_groups[0]["lr"])
    falling = [0.1 * (1 + math.cos(math.pi * t / 4)) / 2 for t in (0, 2, 3, 1)]
    assert rates == pytest.approx(falling) and falling[:2] == pytest.approx([0.1, 0.05])
    assert obj.disc_opt.param_groups[0]["lr"] == obj.config.disc_learning_rate


def test_discriminator_features_read_what_they_say() -> None:
    from didi_cli.models.skills import disc_features

    segment = torch.randn(2, H, OBS + ACT)
    shifted = segment.clone()
    shifted[:, :, :OBS] += 3.0  # the same motion from elsewhere
    disp = disc_features(segment, OBS, "displacement")
    torch.testing.assert_close(disp, disc_features(shifted, OBS, "displacement"))
    final = disc_features(segment, OBS, "final")
    torch.testing.assert_close(final, segment[:, -1, :OBS])
    assert not torch.allclose(final, disc_features(shifted, OBS, "final"))
    assert disc_features(segment, OBS, "absolute").shape == (2, (H - 1) * OBS)
    for kind in ("displacement", "absolute", "final"):
        disc = Discriminator(OBS, H, 3, 16, feature=kind)  # type: ignore[arg-type]
        assert disc(segment).shape == (2, 3)


def test_reward_model_reads_the_first_state_and_the_actions_only() -> None:
    reward = RewardModel(H, OBS, ACT, 16)
    segment = torch.randn(2, H, OBS + ACT)
    moved = segment.clone()
    moved[:, 1:, :OBS] += 5.0  # later planned states change, actions do not
    torch.testing.assert_close(reward(segment), reward(moved))
    moved[:, 0, OBS:] += 1.0
    assert not torch.allclose(reward(segment), reward(moved))


@pytest.mark.parametrize("condition", ["inpaint", "offsets"])
def test_ddim_target_keeps_the_state_and_moves_the_rest(condition: Condition) -> None:
    obj = objective(condition, prior_target="ddim", target_steps=2)
    assert obj.bank is None
    state = obj.starts[:4]
    segment = torch.randn(4, H, OBS + ACT)
    target, _ = obj.prior_target(segment, state)
    torch.testing.assert_close(target[:, 0, :OBS], state)
    assert not torch.allclose(target[:, 1:], segment[:, 1:])


def test_early_fraction_is_the_share_of_states_from_the_first_steps() -> None:
    import numpy as np

    from didi_cli.data.episodes import from_episode_list
    from didi_cli.models.normalizer import Normalizer
    from didi_cli.train.didi import _start_states

    obs = [np.arange(100, dtype=np.float32)[:, None] + 1000 * i for i in range(2)]
    episodes = from_episode_list(obs, [np.zeros((100, 1))] * 2, source="test")
    view = SimpleNamespace(episodes=episodes)
    ids = np.arange(2)
    pool = (Normalizer(2), torch.device("cpu"))  # identity until fitted: raw states

    def every(states: Any) -> np.ndarray:
        return states[torch.arange(len(states))].numpy()

    plain = every(_start_states(view, ids, "any", *pool))  # type: ignore[arg-type]
    np.testing.assert_array_equal(np.sort(plain[:, 0]), np.concatenate([o[:, 0] for o in obs]))
    mixed = every(_start_states(view, ids, "any", *pool, 0.25, 10))  # type: ignore[arg-type]
    early = (mixed[:, 0] % 1000) < 10
    assert abs(early.mean() - (0.25 + 0.75 * 0.1)) < 0.02  # the added copies, plus their own
    initial = every(_start_states(view, ids, "initial", *pool))  # type: ignore[arg-type]
    np.testing.assert_array_equal(initial[:, 0], [0, 1000])


def test_executing_a_plan_follows_its_motion_from_the_given_state() -> None:
    from didi_cli.models.skills import InverseDynamics

    torch.manual_seed(0)
    k = 3
    idm = InverseDynamics(OBS, ACT, lookahead=k)
    plan = torch.randn(4, H, OBS + ACT)
    out = idm.execute(plan)
    torch.testing.assert_close(out[:, :, :OBS], plan[:, :, :OBS])  # the states stay
    state = plan[:, 0, :OBS]
    later = state + plan[:, 1 + k, :OBS] - plan[:, 1, :OBS]  # the plan's motion, moved to s
    torch.testing.assert_close(out[:, 0, OBS:], idm(state, later))
    rows = H - 1 - k
    torch.testing.assert_close(out[:, rows:, OBS:], plan[:, rows:, OBS:])  # nothing that far


def test_medoids_give_separate_modes_separate_representatives() -> None:
    torch.manual_seed(0)
    centres = torch.randn(4, 1, H, OBS + ACT) * 5  # four well-apart behaviours
    samples = (centres + 0.05 * torch.randn(4, 4, H, OBS + ACT)).reshape(1, 16, H, OBS + ACT)
    samples = samples[:, torch.randperm(16)]
    reps = medoids(samples, 4)
    assert reps.shape == (1, 4, H, OBS + ACT)
    nearest_centre = ((reps[0][:, None] - centres[None, :, 0]) ** 2).mean(dim=(2, 3)).argmin(1)
    assert sorted(nearest_centre.tolist()) == [0, 1, 2, 3]
    # every representative is one of the samples, not a blend
    assert all(((samples[0] - r).abs().amax(dim=(1, 2)) == 0).any() for r in reps[0])
    assert medoids(samples, 16) is samples  # as many skills as samples: all of them


def test_matching_gives_each_skill_at_a_state_its_own_column() -> None:
    cost = torch.zeros(2, 3, 3)  # three skills that all prefer column 0
    cost[:, :, 1:] = 1.0
    cost[1, 2, 0] = -1.0  # at the second state skill 2 wants it most
    choice = match(cost)
    assert all(sorted(row.tolist()) == [0, 1, 2] for row in choice)
    assert choice[0, 0] == 0 and choice[1, 2] == 0  # the cheapest claim is served first
    # more skills than columns: every column once before any twice
    crowded = match(torch.rand(5, 5, 2))
    assert all(sorted(row.tolist()) in ([0, 0, 0, 1, 1], [0, 0, 1, 1, 1]) for row in crowded)


def test_matched_batches_hold_every_skill_at_each_state_on_distinct_targets() -> None:
    obj = objective(
        prior_target="nearest-sample", bank_states=4, bank_samples=5, bank_match="matched"
    )
    assert obj.bank is not None and obj.bank.shape[1] == 3  # K = 3 medoids per state
    state, z, idx = obj._batch(obj.starts, 7)
    assert z.tolist() == [0, 1, 2] * 3 and (idx.reshape(3, 3) == idx[::3, None]).all()
    segment = obj.policy(state, torch.nn.functional.one_hot(z, 3).float()).detach()
    target, moved = obj.prior_target(segment, state, obj.bank[idx], None, z)
    for group in target.reshape(3, 3, H, OBS + ACT):  # one state's three skills
        assert (group[0] - group[1]).abs().max() > 0 and (group[1] - group[2]).abs().max() > 0
    assert moved.shape == (9,) and set(moved.tolist()) <= {0.0, 1.0}
    assert "val/moved_off_nearest" in obj.validate()


def test_a_run_whose_skills_came_out_alike_is_named_with_the_remedy() -> None:
    def run(accuracy: float, skills: int = 4, match: str = "matched") -> SimpleNamespace:
        manifest = SimpleNamespace(
            metrics={"val/train_discriminator_accuracy": accuracy},
            config={"skills": skills, "bank_match": match},
        )
        return SimpleNamespace(ref="skills/x@v1", manifest=manifest)

    assert skills_alike(run(0.9)) is None  # type: ignore[arg-type]
    line = skills_alike(run(0.3))  # type: ignore[arg-type]
    assert line is not None and "came out alike" in line and "30%" in line and "25%" in line
    assert "bank_match=matched" not in line  # already matched: more steps is what is left
    assert "bank_match=matched" in str(skills_alike(run(0.3, match="nearest")))  # type: ignore[arg-type]
    assert skills_alike(run(0.5, skills=1)) is None  # type: ignore[arg-type]
