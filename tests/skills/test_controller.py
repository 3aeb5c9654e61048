"""The controller: the closed-loop execution a hand-written loop gets from ``load_skills``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import didi_cli
from didi_cli.envs import make
from didi_cli.errors import UsageError
from didi_cli.eval.closed_loop import max_rewards
from didi_cli.eval.evaluate import EvalConfig, evaluate
from didi_cli.skills import Behaviour
from didi_cli.store import Store

STEPS, EPISODES = 24, 3


def _hand_written_loop(
    skills: Behaviour, skill: int, seed: int, execute: int | None
) -> list[float]:
    env = make("didi/PushT-v0")
    controller = skills.controller(skill, execute=execute)
    obs, _ = env.reset(seed=seed)
    controller.reset()
    rewards = []
    for _ in range(STEPS):
        action = controller.act(obs)
        assert env.action_space.contains(action)
        obs, reward, terminated, truncated, _ = env.step(action)
        rewards.append(float(reward))
        if terminated or truncated:
            break
    return rewards


@pytest.mark.parametrize("execute", [None, 4])  # the artifact's own, and 4
def test_a_hand_written_loop_reproduces_the_evaluation(trained: Path, execute: int | None) -> None:
    store = Store(trained)
    config = EvalConfig(
        episodes=EPISODES, max_steps=STEPS, samples=8, repeats=2, replan_every=execute
    )
    result = evaluate(store, store.resolve("skills/push-t-mix"), config, {"rollouts"})
    skills = didi_cli.load_skills("skills/push-t-mix", store=trained)
    for k in range(skills.num_skills):
        mine = [
            max([0.0, *_hand_written_loop(skills, k, seed, execute)]) for seed in range(EPISODES)
        ]
        np.testing.assert_allclose(mine, max_rewards(result.rollouts[k]), atol=1e-4)
        assert result.per_skill[k]["max_reward"] == pytest.approx(np.mean(mine), abs=1e-4)


def test_the_controller_plans_every_execute_steps_and_starts_afresh_on_reset(
    trained: Path,
) -> None:
    skills = didi_cli.load_skills("skills/push-t-mix", store=trained)
    calls = []
    plan_batch = skills.plan_batch

    def counting(obs: np.ndarray, skill: object, past: object = None) -> np.ndarray:
        calls.append(len(obs))
        return plan_batch(obs, skill, past)

    skills.plan_batch = counting  # type: ignore[method-assign]
    controller = skills.controller(0, execute=3)
    obs = make("didi/PushT-v0").reset(seed=0)[0]
    for _ in range(7):
        controller.act(obs)
    assert len(calls) == 3  # steps 0, 3 and 6
    controller.reset()
    controller.act(obs)
    assert len(calls) == 4
    controller.skill = 1  # a new skill: a fresh plan
    controller.act(obs)
    assert len(calls) == 5


def test_execute_beyond_the_plan_is_refused(trained: Path) -> None:
    skills = didi_cli.load_skills("skills/push-t-mix", store=trained)
    with pytest.raises(UsageError, match="outside 1"):
        skills.controller(0, execute=skills.horizon + 1)


class _Seen:
    """A behaviour that reads one observation before the current one and records it."""

    obs_dim, act_dim, horizon, execute, history = 1, 1, 4, 1, 2

    def __init__(self) -> None:
        self.past: list[list[float]] = []

    def plan_batch(self, obs: np.ndarray, skill: object, past: np.ndarray | None) -> np.ndarray:
        assert past is not None
        self.past.append(past[:, 0, 0].tolist())
        return np.zeros((len(obs), self.horizon, 2), np.float32)


def test_the_controller_hands_a_behaviour_the_observations_before() -> None:
    from didi_cli.skills.controller import Controller

    seen = _Seen()
    controller = Controller(seen, 0)
    for t in range(3):
        controller.act(np.array([[float(t)], [10.0 + t]]))
    assert seen.past == [[0.0, 10.0], [0.0, 10.0], [1.0, 11.0]]  # the first step: itself
    controller.reset()
    controller.act(np.array([[7.0], [8.0]]))
    assert seen.past[-1] == [7.0, 8.0]
