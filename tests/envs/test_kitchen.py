"""didi/FrankaKitchen-v1: the flat observation, the state reset, the tasks' completion."""

from __future__ import annotations

import numpy as np
import pytest

from didi_cli.envs import make
from didi_cli.envs.kitchen import (
    KITCHEN_ID,
    LAYOUT,
    NQ,
    NV,
    OBS_DIM,
    TASKS,
    completions,
    first_completions,
    kitchen_available,
    observation_of,
    qpos_index,
    state_of,
)
from didi_cli.errors import UsageError

needs_kitchen = pytest.mark.skipif(
    not kitchen_available(), reason="the kitchen extra (gymnasium-robotics) is not installed"
)

# the goal of each task as the model's qpos entries (Gymnasium Robotics' values)
GOALS = {
    "microwave": {22: -0.75},
    "kettle": {23: -0.23, 24: 0.75, 25: 1.62, 26: 0.99, 27: 0.0, 28: 0.0, 29: -0.06},
    "light switch": {17: -0.69, 18: -0.05},
    "slide cabinet": {19: 0.37},
    "hinge cabinet": {20: 0.0, 21: 1.45},
    "bottom burner": {11: -0.88, 12: -0.01},
    "top burner": {15: -0.92, 16: -0.01},
}


def test_the_layout_covers_the_observation_once() -> None:
    covered = np.concatenate([np.arange(OBS_DIM)[part] for part in LAYOUT.values()])
    assert sorted(covered.tolist()) == list(range(OBS_DIM))
    qpos, qvel = np.arange(NQ, dtype=float), 100 + np.arange(NV, dtype=float)
    obs = observation_of(qpos, qvel)
    assert obs.shape == (OBS_DIM,)
    assert all(obs[qpos_index(i)] == i for i in range(NQ))
    back = state_of(obs)
    assert np.array_equal(back[0], qpos) and np.array_equal(back[1], qvel)


def test_each_task_is_done_at_its_goal_and_not_before() -> None:
    start = np.zeros(OBS_DIM)
    start[qpos_index(25)] = 1.6  # the kettle on its stove, far from the goal's x, y
    start[qpos_index(23)], start[qpos_index(24)], start[qpos_index(26)] = -0.27, 0.35, 1.0
    assert not completions(start).any()
    for k, task in enumerate(TASKS):
        at_goal = start.copy()
        for i, value in GOALS[task].items():
            at_goal[qpos_index(i)] = value
        assert completions(at_goal).tolist() == [j == k for j in range(len(TASKS))], task
    path = np.stack([start] * 5)
    path[3:, qpos_index(22)] = -0.75  # the microwave opens at step 3
    assert first_completions(path).tolist() == [3, -1, -1, -1, -1, -1, -1]
    with pytest.raises(UsageError, match="59 numbers"):
        completions(np.zeros(60))


@needs_kitchen
def test_a_state_reset_replays_exactly_and_seeds_jitter_the_start() -> None:
    env = make(KITCHEN_ID)
    first, _ = env.reset(seed=0)
    assert first.shape == (OBS_DIM,) and env.observation_space.contains(first)
    again, _ = env.reset(seed=0)
    other, _ = env.reset(seed=1)
    assert np.array_equal(first, again) and 0 < np.abs(first - other).max() <= 0.02
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (12, 9))
    env.reset(seed=0)
    recorded = [env.step(a)[0] for a in actions]
    # from the state after step 4, the same actions give the same states
    got, _ = env.reset(seed=5, options={"state": recorded[3]})
    assert np.array_equal(got, recorded[3])
    replay = [env.step(a)[0] for a in actions[4:]]
    np.testing.assert_allclose(replay, recorded[4:], rtol=0, atol=1e-9)
    _, _, _, _, info = env.step(actions[0])
    assert info["is_success"] is False and info["episode_task_completions"] == []
    with pytest.raises(UsageError, match="shape"):
        env.reset(options={"state": np.zeros(60)})
    env.close()


@needs_kitchen
def test_it_renders_offscreen_at_the_asked_size() -> None:
    env = make(KITCHEN_ID, render_mode="rgb_array", size=64)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (64, 64, 3) and frame.std() > 5  # a scene, not a blank
    env.close()


@needs_kitchen
def test_unknown_tasks_are_refused() -> None:
    import gymnasium as gym

    with pytest.raises(UsageError, match="unknown Kitchen task"):
        gym.make(KITCHEN_ID, tasks=["dishes"])


def test_a_missing_extra_names_the_install(monkeypatch: pytest.MonkeyPatch) -> None:
    import didi_cli.envs.kitchen as kitchen

    monkeypatch.setattr(kitchen, "kitchen_available", lambda: False)
    with pytest.raises(UsageError, match="needs gymnasium-robotics") as e:
        kitchen.make_kitchen_env()
    assert "didi-cli[kitchen]" in (e.value.hint or "")


@needs_kitchen
def test_a_mujoco_outside_the_pinned_range_is_named(monkeypatch: pytest.MonkeyPatch) -> None:
    # Gymnasium Robotics 1.4's joint-type assertion, as it fails on mujoco >= 3.12
    from gymnasium_robotics.envs.franka_kitchen import kitchen_env

    def fails(**kwargs: object) -> None:
        raise AssertionError

    monkeypatch.setattr(kitchen_env, "KitchenEnv", fails)
    from didi_cli.envs.kitchen import make_kitchen_env

    with pytest.raises(UsageError, match="does not work with mujoco") as e:
        make_kitchen_env()
    assert "mujoco>=3.10,<3.12" in (e.value.hint or "")
