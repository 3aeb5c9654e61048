"""The push-mix generator: determinism, balance, distinct strategies, valid episodes."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import numpy.typing as npt
import pytest
from pydantic import ValidationError

from didi_cli.data.episodes import Episodes, EvalLabels
from didi_cli.data.generators import GENERATORS
from didi_cli.data.generators.push_mix import (
    STRATEGIES,
    STRATEGY_NAMES,
    PushMixConfig,
    generate_push_mix,
    run_episode,
    sample_start,
)
from didi_cli.envs import GOAL_POSE, PushEnv, centre_of_mass, coverage_of_poses
from didi_cli.envs import reward_from_coverage as reward_of

F64 = npt.NDArray[np.float64]
SHAPE_NAMES = ("T", "F", "7")


def _centre_of_mass(shape: str, obs: npt.NDArray[np.floating]) -> F64:
    """World centre of mass of the block, obs (N, 5) -> (N, 2)."""
    cx, cy = centre_of_mass(shape)
    c, s = np.cos(obs[:, 4]), np.sin(obs[:, 4])
    return np.column_stack([obs[:, 2] + c * cx - s * cy, obs[:, 3] + s * cx + c * cy])


@pytest.fixture(scope="module", params=SHAPE_NAMES)
def generated(request: pytest.FixtureRequest) -> tuple[PushMixConfig, Episodes, EvalLabels]:
    config = PushMixConfig(shape=request.param, episodes=24, seed=3)
    episodes, labels = generate_push_mix(config)
    return config, episodes, labels


def test_registry_maps_the_name_to_config_and_function() -> None:
    config_cls, generate = GENERATORS["push-mix"]
    assert config_cls is PushMixConfig and generate is generate_push_mix


def test_config_is_strict_and_frozen() -> None:
    with pytest.raises(ValidationError):
        PushMixConfig(episodes=0)
    with pytest.raises(ValidationError):
        PushMixConfig(shape="L")  # type: ignore[arg-type]
    with pytest.raises(ValidationError):
        PushMixConfig(episodes=4, colour="red")  # type: ignore[call-arg]
    with pytest.raises(ValidationError, match="low <= high"):
        PushMixConfig(push_speed=(4.0, 2.0))
    config = PushMixConfig()
    assert (config.shape, config.episodes, config.seed) == ("T", 800, 0)
    with pytest.raises(ValidationError):
        config.seed = 1


def test_same_config_gives_identical_bytes_and_seeds_differ() -> None:
    config = PushMixConfig(shape="7", episodes=6, seed=11)
    (a, la), (b, lb) = generate_push_mix(config), generate_push_mix(config)
    for key in ("observations", "actions", "rewards", "terminals", "timeouts"):
        x, y = getattr(a, key), getattr(b, key)
        assert np.array_equal(x, y) and x.tobytes() == y.tobytes(), key
    assert la.mode.tobytes() == lb.mode.tobytes() and la.names == lb.names
    other, _ = generate_push_mix(config.model_copy(update={"seed": 12}))
    assert other.observations.shape != a.observations.shape or not np.array_equal(
        other.observations, a.observations
    )


def test_progress_is_reported_after_each_episode() -> None:
    calls: list[tuple[int, int]] = []
    generate_push_mix(PushMixConfig(episodes=3, seed=0), progress=lambda d, t: calls.append((d, t)))
    assert calls == [(1, 3), (2, 3), (3, 3)]


def test_modes_are_balanced(generated: tuple[PushMixConfig, Episodes, EvalLabels]) -> None:
    config, episodes, labels = generated
    assert labels.names == STRATEGY_NAMES and len(STRATEGY_NAMES) >= 4
    assert labels.mode.dtype == np.int64 and labels.mode.shape == (episodes.num_transitions,)
    per_episode = np.array([labels.mode[s][0] for s in episodes.episode_slices()])
    for sl, mode in zip(episodes.episode_slices(), per_episode, strict=True):
        assert np.all(labels.mode[sl] == mode)  # one strategy per episode
    counts = np.bincount(per_episode, minlength=len(STRATEGIES))
    assert counts.max() - counts.min() <= 1 and counts.sum() == config.episodes
    assert len(set(per_episode[:8].tolist())) > 1  # shuffled, not blocks of one mode


def test_episodes_are_closed_and_inside_the_space(
    generated: tuple[PushMixConfig, Episodes, EvalLabels],
) -> None:
    config, episodes, _ = generated
    assert episodes.num_episodes == config.episodes
    assert not episodes.terminals.any()
    assert episodes.timeouts.sum() == config.episodes and episodes.timeouts[-1]
    lengths = episodes.episode_ends - episodes.episode_starts
    assert lengths.min() >= 30 and lengths.max() < config.max_steps
    assert 80 <= lengths.mean() <= 160, lengths.mean()
    space = PushEnv(config.shape).observation_space
    assert isinstance(space, gym.spaces.Box)
    assert episodes.obs_dim == 5 and episodes.act_dim == 2
    obs = episodes.observations.astype(np.float64)
    assert np.all(obs >= space.low) and np.all(obs <= space.high)
    assert episodes.actions.min() >= 0.0 and episodes.actions.max() <= 512.0


def test_rewards_are_the_env_reward(generated: tuple[PushMixConfig, Episodes, EvalLabels]) -> None:
    config, episodes, _ = generated
    for sl in episodes.episode_slices()[:6]:
        # rewards[t] scores the state that action t led to, i.e. observations[t + 1].
        nxt = episodes.observations[sl][1:, 2:5].astype(np.float64)
        expected = reward_of(coverage_of_poses(config.shape, nxt, GOAL_POSE))
        assert np.allclose(episodes.rewards[sl][:-1], expected, atol=2e-3)


def test_final_positions_separate_the_strategies(
    generated: tuple[PushMixConfig, Episodes, EvalLabels],
) -> None:
    config, episodes, labels = generated
    ends = episodes.episode_ends
    final = _centre_of_mass(config.shape, episodes.observations[ends - 1])
    mode = labels.mode[ends - 1]
    # Leave-one-out nearest centroid on the final centre of mass.
    correct = 0
    for i in range(len(final)):
        keep = np.arange(len(final)) != i
        centroids = np.stack([final[keep & (mode == k)].mean(0) for k in range(len(STRATEGIES))])
        correct += int(np.argmin(np.linalg.norm(centroids - final[i], axis=1)) == mode[i])
    accuracy = correct / len(final)
    assert accuracy > 0.95, accuracy
    # Each strategy moved the block its own way, well beyond the start jitter.
    start = _centre_of_mass(config.shape, episodes.observations[episodes.episode_starts])
    for k, (_, direction) in enumerate(STRATEGIES):
        moved = (final[mode == k] - start[mode == k]) @ np.asarray(direction)
        assert moved.min() > 90.0, (STRATEGY_NAMES[k], moved.min())


def test_start_states_do_not_depend_on_the_strategy(
    generated: tuple[PushMixConfig, Episodes, EvalLabels],
) -> None:
    config, episodes, _ = generated
    start = episodes.observations[episodes.episode_starts].astype(np.float64)
    com = _centre_of_mass(config.shape, start)
    assert np.abs(com - 256.0).max() <= config.start_jitter + 1e-3
    # The same start state admits every strategy: run all of them from one state.
    env = PushEnv(config.shape)
    state = sample_start(config.shape, np.random.default_rng(5), config.start_jitter)
    finals = []
    for mode, (_, direction) in enumerate(STRATEGIES):
        record = run_episode(env, mode, state, np.random.default_rng(6), config)
        moved = _centre_of_mass(config.shape, record.observations[[0, -1]])
        assert (moved[1] - moved[0]) @ np.asarray(direction) > 90.0
        finals.append(moved[1])
    gaps = [np.linalg.norm(a - b) for i, a in enumerate(finals) for b in finals[i + 1 :]]
    assert min(gaps) > 120.0


@pytest.mark.parametrize("shape", SHAPE_NAMES)
def test_agent_walks_round_without_touching_the_block(shape: str) -> None:
    config = PushMixConfig.model_validate({"shape": shape})
    env = PushEnv(shape)
    rng = np.random.default_rng(2)
    for episode in range(8):
        state = sample_start(shape, rng, config.start_jitter)
        record = run_episode(env, episode % len(STRATEGIES), state, rng, config)
        before_push = record.observations[: record.push_start + 1, 2:5]
        assert np.abs(before_push - record.observations[0, 2:5]).max() < 1e-6
        # The push starts on the side opposite the push direction.
        com = _centre_of_mass(shape, record.observations[[record.push_start]])[0]
        agent = record.observations[record.push_start, :2]
        direction = np.asarray(STRATEGIES[episode % len(STRATEGIES)][1])
        cos = (com - agent) @ direction / np.linalg.norm(com - agent)
        assert cos > math.cos(math.radians(30.0))
