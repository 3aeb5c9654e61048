"""Every env didi registers, as Gymnasium users expect it: check_env, gym.make, make_vec,
and the state reset through each of them."""

from __future__ import annotations

import tomllib
import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from didi_cli.envs import (
    LOCOMOTION_IDS,
    default_execute,
    locomotion_name,
    make,
    push_shape,
    register_envs,
    registered_ids,
    simulable,
    starts_at,
)
from didi_cli.envs.kitchen import is_kitchen, kitchen_available
from didi_cli.envs.locomotion import mujoco_available
from didi_cli.errors import UsageError

DATASETS = Path(__file__).resolve().parents[2] / "datasets.toml"


def _needs_mujoco(env_id: str) -> Any:
    if is_kitchen(env_id):
        skip, reason = not kitchen_available(), "the kitchen extra is not installed"
    else:
        skip = locomotion_name(env_id) is not None and not mujoco_available()
        reason = "the mujoco extra is not installed"
    return pytest.param(env_id, marks=pytest.mark.skipif(skip, reason=reason))


ALL_IDS = [_needs_mujoco(env_id) for env_id in registered_ids()]


def _quietly(fn: Any, *args: Any, **kwargs: Any) -> Any:
    # check_env's advice (a symmetric action space, finite observation bounds, check the
    # unwrapped env, v5 is newer) does not apply: an absolute-position action, Gymnasium's
    # own MuJoCo spaces, v4 chosen for D4RL's dynamics. Errors still raise.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fn(*args, **kwargs)


def test_the_registered_ids_are_exactly_didis() -> None:
    register_envs()
    ours = {env_id for env_id in gym.registry if env_id.startswith("didi/")}
    assert ours == set(registered_ids())
    assert {"didi/HalfCheetah-v4", "didi/Hopper-v4", "didi/Walker2d-v4"} <= ours


def test_every_dataset_env_is_one_didi_makes() -> None:
    envs = {
        entry["env"]
        for entry in tomllib.loads(DATASETS.read_text()).values()
        if isinstance(entry, dict) and "env" in entry
    }
    assert envs
    for env_id in envs:
        didi_id = env_id if env_id.startswith("didi/") else f"didi/{env_id}"
        assert didi_id in registered_ids(), env_id
        if is_kitchen(env_id):
            assert simulable(env_id) == kitchen_available()
        else:
            assert simulable(env_id) == (locomotion_name(env_id) is None or mujoco_available())


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_check_env_passes(env_id: str) -> None:
    # check_env also rebuilds the env from its spec in every declared render mode
    env = _quietly(gym.make, env_id)
    _quietly(check_env, env)
    env.close()
    if push_shape(env_id) is not None:  # and rendering from the start (cheap for Push)
        env = _quietly(gym.make, env_id, render_mode="rgb_array")
        _quietly(check_env, env)
        env.close()


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_make_and_make_vec_step_and_reset_to_a_state(env_id: str) -> None:
    env = _quietly(gym.make, env_id)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        obs, *_ = env.step(env.action_space.sample())
    again, _ = env.reset(seed=1, options={"state": obs})
    assert starts_at(env_id, obs, again) and np.allclose(again, obs, atol=1e-9)
    env.close()

    vec = _quietly(gym.make_vec, env_id, num_envs=2, vectorization_mode="sync")
    first, _ = vec.reset(seed=0)
    assert first.shape == (2, *env.observation_space.shape)
    assert not np.array_equal(first[0], first[1])  # seeds 0 and 1
    vec.action_space.seed(0)
    for _ in range(3):
        obs, reward, *_ = vec.step(vec.action_space.sample())
        assert obs.shape == first.shape and reward.shape == (2,)
    # options go to both envs: both start at the requested state
    both, _ = vec.reset(seed=2, options={"state": obs[0]})
    assert np.allclose(both, obs[0], atol=1e-9)
    vec.close()


@pytest.mark.skipif(not mujoco_available(), reason="the mujoco extra is not installed")
def test_gymnasiums_own_locomotion_ids_make_didis() -> None:
    for didi_id, base in LOCOMOTION_IDS.items():
        env = make(base)
        assert env.spec is not None and env.spec.id == didi_id
        assert env.spec.max_episode_steps == gym.spec(base).max_episode_steps
        env.close()


def test_push_start_states_match_up_to_the_observation() -> None:
    state = np.array([300.0, 520.0, 256.0, 256.0, -0.5])  # y past the wall, angle < 0
    env = make("didi/PushT-v0")
    obs, _ = env.reset(options={"state": state})
    assert obs[1] == 512.0 and obs[4] == pytest.approx(2 * np.pi - 0.5)
    assert starts_at("didi/PushT-v0", state, obs)
    # a hair below 0 wraps to a hair below 2pi: the same angle
    near = np.array([300.0, 300.0, 256.0, 256.0, 0.0])
    assert starts_at("didi/PushT-v0", near, near + np.array([0, 0, 0, 0, 2 * np.pi - 1e-9]))
    assert not starts_at("didi/PushT-v0", near, near + np.array([0, 0, 1e-3, 0, 0]))
    assert not starts_at("didi/PushT-v0", near, near[:4])


@pytest.mark.skipif(not mujoco_available(), reason="the mujoco extra is not installed")
def test_locomotion_start_states_match_with_their_clipped_velocities() -> None:
    env = make("Hopper-v4")
    obs, _ = env.reset(seed=0)
    fast = obs.copy()
    fast[5] = 15.0  # Hopper reports its velocities clipped to +-10
    got, _ = env.reset(options={"state": fast})
    assert got[5] == 10.0 and starts_at("Hopper-v4", fast, got)
    assert not starts_at("Hopper-v4", obs, env.reset(seed=3)[0])  # its own random start
    env.close()


@pytest.mark.skipif(not mujoco_available(), reason="the mujoco extra is not installed")
def test_locomotion_versions_without_the_state_reset_are_refused() -> None:
    assert not simulable("HalfCheetah-v2")
    with pytest.raises(UsageError, match="no state-resettable HalfCheetah-v2"):
        make("HalfCheetah-v2")


def test_plans_run_whole_unless_the_body_needs_feedback_every_step() -> None:
    for env_id in ("didi/PushT-v0", "didi/PushT-legacy-v0", "didi/FrankaKitchen-v1", None):
        assert default_execute(env_id, 32) == 32
    for env_id in ("HalfCheetah-v4", "didi/Hopper-v5", "didi/Walker2d-v4"):
        assert default_execute(env_id, 32) == 1
