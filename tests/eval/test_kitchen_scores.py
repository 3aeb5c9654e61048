"""Kitchen's closed-loop scores: which tasks each skill's episodes complete."""

from __future__ import annotations

import numpy as np

from didi_cli.envs.kitchen import OBS_DIM, qpos_index
from didi_cli.eval.closed_loop import kitchen_scores
from didi_cli.eval.rollout import Rollouts

MICROWAVE, SLIDE = qpos_index(22), qpos_index(19)


def _rollouts(opens: list[tuple[int, int]], steps: int = 40) -> Rollouts:
    """One episode per (joint, step): that joint set to its goal from that step on (-1:
    nothing done); the kettle is far from its goal throughout."""
    n = len(opens)
    obs = np.zeros((n, steps + 1, OBS_DIM))
    obs[:, :, qpos_index(25)] = 3.0
    goals = {MICROWAVE: -0.75, SLIDE: 0.37}
    for i, (joint, at) in enumerate(opens):
        if at >= 0:
            obs[i, at:, joint] = goals[joint]
        obs[i, :, 0] = np.linspace(0, 1, steps + 1) * (1 + i)  # the arm moves
    return Rollouts(
        observations=obs,
        actions=np.zeros((n, steps, 9)),
        rewards=np.zeros((n, steps)),
        lengths=np.full(n, steps),
        success=np.zeros(n, dtype=bool),
        final_info=[{} for _ in range(n)],
    )


def test_each_skills_main_task_and_the_tasks_the_skills_cover() -> None:
    results = [
        _rollouts([(MICROWAVE, 5), (MICROWAVE, 9), (SLIDE, -1)]),  # the microwave, 2 of 3
        _rollouts([(SLIDE, 30), (SLIDE, -1), (SLIDE, -1)]),  # the slide once: not its main
        _rollouts([(SLIDE, -1)] * 3),  # nothing
    ]
    std = np.ones(OBS_DIM)
    metrics, per_skill = kitchen_scores(results, std)
    assert per_skill[0]["main_task"] == "microwave"
    assert per_skill[0]["main_task_share"] == round(2 / 3, 4)
    assert per_skill[0]["completed"] == {"microwave": round(2 / 3, 4)}
    assert per_skill[1]["main_task"] == "slide cabinet"
    assert per_skill[2]["main_task"] == "none" and per_skill[2]["completed"] == {}
    # a main task counts where the skill completes it at least half the time
    assert metrics["kitchen_main_tasks"] == 1.0
    assert metrics["kitchen_tasks_done"] == 2.0
    assert metrics["tasks_per_episode"] == round(3 / 9, 6)


def test_a_task_done_from_the_start_is_not_completed_by_the_skill() -> None:
    metrics, per_skill = kitchen_scores([_rollouts([(MICROWAVE, 0)] * 2)], np.ones(OBS_DIM))
    assert per_skill[0]["main_task"] == "none" and metrics["kitchen_tasks_done"] == 0.0
