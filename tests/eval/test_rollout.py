"""Closed-loop rollouts: plans, executed actions, schedules."""

from __future__ import annotations

from typing import Any

import numpy as np

from didi_cli.eval.rollout import rollout


class Recorder:
    """Plans whose k-th action is the point (100 + 10 * skill, 100 + k): which plan and
    which of its actions ran can be read off the executed actions."""

    obs_dim, act_dim, horizon = 5, 2, 8

    def __init__(self) -> None:
        self.calls = 0

    def plan_batch(self, obs: Any, skill: Any) -> np.ndarray:
        self.calls += 1
        b = len(obs)
        plan = np.zeros((b, self.horizon, 7), np.float32)
        plan[:, :, 5] = 100 + 10 * int(skill)
        plan[:, :, 6] = 100 + np.arange(self.horizon)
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
