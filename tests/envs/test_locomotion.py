"""MuJoCo locomotion: D4RL's normalised score, envs that reset to a state, headless rendering."""

from __future__ import annotations

import numpy as np
import pytest

from didi_cli.envs import make
from didi_cli.envs.locomotion import (
    D4RL_REFERENCE,
    locomotion_name,
    mujoco_available,
    normalized_score,
    render_check,
    torso_path,
)
from didi_cli.errors import UsageError


@pytest.mark.parametrize("name", sorted(D4RL_REFERENCE))
def test_the_reference_returns_score_0_and_100(name: str) -> None:
    low, high = D4RL_REFERENCE[name]
    np.testing.assert_allclose(normalized_score(name, [low, high]), [0.0, 100.0])


def test_known_returns_give_d4rl_values() -> None:
    # worked out by hand from D4RL's REF_MIN_SCORE / REF_MAX_SCORE (method.md section 8),
    # so a wrong constant in the table fails here
    assert normalized_score("HalfCheetah-v4", 5000.0) == pytest.approx(42.530027, abs=1e-6)
    assert normalized_score("hopper-medium-v2", 1616.0) == pytest.approx(50.276109, abs=1e-6)
    assert normalized_score("walker2d-medium-replay-v2", 3000.0) == pytest.approx(
        65.314439, abs=1e-6
    )


def test_names_map_to_their_environment() -> None:
    assert locomotion_name("halfcheetah_medium_replay-v2") == "halfcheetah"
    assert locomotion_name("didi/PushT-v0") is None


mujoco_envs = pytest.mark.skipif(not mujoco_available(), reason="the mujoco extra is not installed")


@mujoco_envs
@pytest.mark.parametrize("env_id", ["HalfCheetah-v4", "Hopper-v4", "Walker2d-v4", "HalfCheetah-v5"])
def test_reset_to_an_observation_puts_the_body_in_that_state(env_id: str) -> None:
    env = make(env_id)
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        obs, *_ = env.step(0.5 * np.ones(env.action_space.shape))
    later = [env.step(np.zeros(env.action_space.shape))[0] for _ in range(3)]
    again, _ = env.reset(seed=1, options={"state": obs})
    np.testing.assert_allclose(again, obs, atol=1e-12)
    replayed = [env.step(np.zeros(env.action_space.shape))[0] for _ in range(3)]
    np.testing.assert_allclose(replayed, later, atol=1e-8)  # same state, same dynamics
    with pytest.raises(UsageError, match="observations are"):
        env.reset(options={"state": obs[:-1]})
    env.close()


@mujoco_envs
def test_locomotion_renders_offscreen_headless() -> None:
    env = make("HalfCheetah-v4", render_mode="rgb_array", size=64)
    env.reset(seed=0)
    frame = render_check(env)
    assert frame.shape == (64, 64, 3) and frame.std() > 0  # a picture, not a blank
    env.close()


def test_torso_path_integrates_velocity_and_stops_at_the_end() -> None:
    obs = np.zeros((1, 5, 17))
    obs[0, :, 8] = 2.0  # 2 m/s forward, 0.05 s per step
    obs[0, :, 0] = 0.1
    path = torso_path("HalfCheetah-v4", obs, np.array([3]))
    np.testing.assert_allclose(path[0, :, 0], [0.0, 0.1, 0.2, 0.3, 0.3])
    np.testing.assert_allclose(path[0, :, 1], 0.1)
