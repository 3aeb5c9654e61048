"""Closed-loop rollouts: plans, executed actions, schedules, refused start states, and the
same episodes whichever way the envs are stepped."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from didi_cli.errors import ExitCode, StateResetError
from didi_cli.eval.rollout import rollout


class Recorder:
    """Plans whose k-th action is the point (100 + 10 * skill, 100 + k): which plan and
    which of its actions ran can be read off the executed actions."""

    obs_dim, act_dim, horizon, execute, history = 5, 2, 8, 1, 1

    def __init__(self) -> None:
        self.calls = 0

    def plan_batch(self, obs: Any, skill: Any, past: Any = None) -> np.ndarray:
        self.calls += 1
        b = len(obs)
        plan = np.zeros((b, self.horizon, 7), np.float32)
        plan[:, :, 5] = 100 + 10 * int(skill)
        plan[:, :, 6] = 100 + np.arange(self.horizon)
        return plan


class Wild(Recorder):
    """Plans that aim far outside the workspace."""

    def plan_batch(self, obs: Any, skill: Any, past: Any = None) -> np.ndarray:
        plan = super().plan_batch(obs, skill)
        plan[:, :, 5:] = [-300.0, 5000.0]
        return plan


START = np.array([[300.0, 300.0, 256.0, 256.0, 0.0]])


def test_replan_every_executes_that_many_planned_actions() -> None:
    planner = Recorder()
    r = rollout(planner, 0, "didi/PushT-v0", START, max_steps=10, replan_every=4)
    assert planner.calls == 3  # steps 0, 4, 8
    assert r.actions[0, :, 1].tolist() == [100, 101, 102, 103, 100, 101, 102, 103, 100, 101]


def test_a_switch_of_skill_starts_a_fresh_plan() -> None:
    planner = Recorder()
    r = rollout(
        planner, lambda t: 0 if t < 6 else 2, "didi/PushT-v0", START, max_steps=10, replan_every=4
    )
    assert r.actions[0, :, 0].tolist() == [100] * 6 + [120] * 4
    assert r.actions[0, :, 1].tolist() == [100, 101, 102, 103, 100, 101, 100, 101, 102, 103]


def test_exploration_noise_is_recorded_as_the_env_executes_it() -> None:
    noise = np.full((1, 5, 2), 1000.0)  # far outside the workspace
    r = rollout(Recorder(), 0, "didi/PushT-v0", START, max_steps=5, noise=noise)
    assert (r.actions == 512.0).all()


def test_actions_leave_inside_the_action_space() -> None:
    r = rollout(Wild(), 0, "didi/PushT-v0", START, max_steps=3)
    assert (r.actions[..., 0] == 0.0).all() and (r.actions[..., 1] == 512.0).all()


def test_without_starts_episodes_begin_at_the_envs_own_seeded_reset() -> None:
    from didi_cli.envs import make

    r = rollout(Recorder(), 0, "didi/PushT-v0", episodes=3, seed=7, max_steps=2)
    for i in range(3):
        expected, _ = make("didi/PushT-v0").reset(seed=7 + i)
        assert np.array_equal(r.observations[i, 0], expected)
    again = rollout(Recorder(), 1, "didi/PushT-v0", episodes=3, seed=7, max_steps=2)
    assert np.array_equal(again.observations[:, 0], r.observations[:, 0])  # any skill


def test_the_behaviours_own_execute_is_the_default() -> None:
    planner = Recorder()
    planner.execute = 4
    r = rollout(planner, 0, "didi/PushT-v0", START, max_steps=6)
    assert planner.calls == 2 and r.actions[0, :, 1].tolist() == [100, 101, 102, 103, 100, 101]


# --- start states that an env ignores ----------------------------------------------------
class IgnoresState(gym.Env[np.ndarray, np.ndarray]):
    """A Push-shaped env whose reset starts at its own random state whatever it is asked."""

    def __init__(self) -> None:
        self.observation_space = gym.spaces.Box(0.0, 512.0, shape=(5,), dtype=np.float64)
        self.action_space = gym.spaces.Box(0.0, 512.0, shape=(2,), dtype=np.float64)
        self.state = np.zeros(5)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.state = self.np_random.uniform(0.0, 6.0, size=5)
        return self.state.copy(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        return self.state.copy(), 0.0, False, False, {}


IGNORES_STATE = "didi-test/IgnoresState-v0"
if IGNORES_STATE not in gym.registry:
    gym.register(IGNORES_STATE, entry_point=IgnoresState, max_episode_steps=5)


def test_an_env_that_ignores_the_start_state_is_refused_in_one_line() -> None:
    with pytest.raises(StateResetError, match="ignored reset") as caught:
        rollout(Recorder(), 0, IGNORES_STATE, START, max_steps=2)
    assert caught.value.code == ExitCode.USAGE and "\n" not in str(caught.value)
    assert "episode 0 started at [" in str(caught.value)
    # without start states the env's own resets are what was asked for
    r = rollout(Recorder(), 0, IGNORES_STATE, episodes=2, max_steps=2)
    assert r.lengths.tolist() == [2, 2]


def test_push_starts_are_checked_up_to_its_observation() -> None:
    # past the wall and a negative angle: the env reports them clipped and wrapped
    start = np.array([[300.0, 515.0, 256.0, 256.0, -0.5]])
    r = rollout(Recorder(), 0, "didi/PushT-v0", start, max_steps=1)
    assert r.observations[0, 0, 1] == 512.0


# --- the vector envs give the same episodes ------------------------------------------------
class Chaser(Recorder):
    """Plans that depend on each row's own observation only (aim at the block, offset by
    the step within the plan), so batching cannot change an episode."""

    def plan_batch(self, obs: Any, skill: Any, past: Any = None) -> np.ndarray:
        plan = super().plan_batch(obs, skill)
        o = np.asarray(obs)
        plan[:, :, 5:] = o[:, None, 2:4] + 7.0 * np.arange(self.horizon)[None, :, None] - 20.0
        return plan


def test_vector_and_single_env_paths_give_the_same_episodes() -> None:
    starts = np.array(
        [[300.0, 300.0, 256.0, 256.0, 0.0], [100.0, 120.0, 300.0, 200.0, 1.0], START[0]]
    )
    # episode 0 succeeds at once (a huge goal radius): it ends while the others go on
    options = [{"goal_radius": 1000.0}, {}, {"goal_pose": (200.0, 200.0, 0.5)}]
    common: dict[str, Any] = {"max_steps": 12, "replan_every": 3}
    runs = [
        rollout(Chaser(), 0, "didi/PushT-v0", starts, options=options, vector=vector, **common)
        for vector in ("none", "sync", "async")
    ]
    alone = [
        rollout(
            Chaser(), 0, "didi/PushT-v0", starts[i : i + 1], options=options[i : i + 1], **common
        )
        for i in range(3)
    ]
    single = runs[0]
    assert single.lengths.tolist() == [1, 12, 12] and single.success.tolist()[0]
    assert np.abs(np.diff(single.observations[1], axis=0)).sum() > 0  # it moved
    for r in runs[1:]:
        for field in ("observations", "actions", "rewards", "lengths", "success"):
            assert np.array_equal(getattr(r, field), getattr(single, field)), field
        for got, want in zip(r.final_info, single.final_info, strict=True):
            assert got.keys() == want.keys()
            assert got["coverage"] == want["coverage"]
            assert np.array_equal(got["goal_pose"], want["goal_pose"])
    for i, r in enumerate(alone):
        assert np.array_equal(r.observations[0], single.observations[i])
        assert np.array_equal(r.actions[0], single.actions[i])


def test_vector_paths_reset_with_the_same_seeds() -> None:
    kwargs: dict[str, Any] = {"episodes": 3, "seed": 4, "max_steps": 3}
    single = rollout(Recorder(), 0, "didi/PushT-v0", **kwargs)
    for vector in ("sync", "async"):
        r = rollout(Recorder(), 0, "didi/PushT-v0", vector=vector, **kwargs)  # type: ignore[arg-type]
        assert np.array_equal(r.observations, single.observations)
