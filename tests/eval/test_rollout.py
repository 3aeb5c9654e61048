"""Closed-loop rollouts: plans, executed actions, schedules."""

from __future__ import annotations

from typing import Any

import numpy as np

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
