"""The built-in locomotion mixture: behaviour policies found by ARS, recorded with noise."""

from __future__ import annotations

import numpy as np
import pytest

from didi_cli.data.generators.locomotion_mix import (
    LocomotionMixConfig,
    generate_locomotion_mix,
    speed_term,
)
from didi_cli.envs import make
from didi_cli.envs.locomotion import mujoco_available

pytestmark = pytest.mark.skipif(not mujoco_available(), reason="the mujoco extra is not installed")

TINY = {
    "episodes": 4,
    "episode_steps": 40,
    "search_iterations": 3,
    "search_directions": 2,
    "search_top": 1,
    "search_steps": 20,
}


def test_same_seed_same_data_and_balanced_labels() -> None:
    config = LocomotionMixConfig(behaviours={"run": "max", "back": "speed:-2"}, **TINY)
    a, labels = generate_locomotion_mix(config)
    b, _ = generate_locomotion_mix(config)
    np.testing.assert_array_equal(a.observations, b.observations)
    np.testing.assert_array_equal(a.actions, b.actions)
    assert a.num_episodes == 4 and a.num_transitions == 160 and a.obs_dim == 17
    assert labels.names == ("run", "back")
    per_episode = labels.mode[a.episode_starts]
    assert sorted(per_episode.tolist()) == [0, 0, 1, 1]
    assert a.timeouts[a.episode_ends - 1].all() and not a.terminals.any()


def test_recorded_rewards_are_the_envs_own() -> None:
    config = LocomotionMixConfig(behaviours={"walk": "speed:1"}, **{**TINY, "episodes": 1})
    data, _ = generate_locomotion_mix(config)
    env = make("HalfCheetah-v4")
    for t in (0, 17, 38):  # replay a transition from its recorded state
        env.reset(options={"state": data.observations[t].astype(np.float64)})
        _, reward, *_ = env.step(data.actions[t])
        assert reward == pytest.approx(float(data.rewards[t]), abs=1e-4)


def test_the_search_finds_the_behaviour_it_was_asked_for() -> None:
    # a few ARS updates already part a forward runner from a backward one; with 4 directions
    # and 100-step episodes they do at seeds 0-4 by 0.5 m/s or more (with 2 directions and
    # 50 steps they did at 3 of 5 seeds, and failed at seed 0 on mujoco 3.11)
    velocities = {}
    search = {"search_iterations": 15, "search_steps": 100, "search_directions": 4}
    for name, spec in (("forward", "max"), ("backward", "speed:-3")):
        config = LocomotionMixConfig(
            behaviours={name: spec},
            **{**TINY, "episodes": 1, **search, "search_top": 2},
            action_noise=(0.0, 0.0),
        )
        data, _ = generate_locomotion_mix(config)
        velocities[name] = float(data.observations[:, 8].mean())
    assert velocities["forward"] > velocities["backward"] + 0.5


def test_speed_terms_and_bad_specs() -> None:
    assert speed_term("max")(2.5) == 2.5
    assert speed_term("speed:3")(1.0) == -2.0
    with pytest.raises(ValueError, match="'max' or 'speed:C'"):
        LocomotionMixConfig(behaviours={"x": "fast"})
    with pytest.raises(ValueError, match="search_top"):
        LocomotionMixConfig(search_top=20)
