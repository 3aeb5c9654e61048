"""The downstream Push tasks and their expert."""

from __future__ import annotations

import numpy as np
from shapely.geometry import box

from didi_cli.envs.push import PushEnv
from didi_cli.envs.shapes import block_polygon
from didi_cli.finetune.tasks import expert_demos, push_tasks


def test_the_suite_is_fixed_by_its_seed() -> None:
    assert push_tasks("F", 3, seed=1) == push_tasks("F", 3, seed=1)
    assert push_tasks("F", 3, seed=1) != push_tasks("F", 3, seed=2)


def test_every_task_is_clear_at_the_start_and_solved_by_its_expert() -> None:
    for task in push_tasks("T", 3, seed=0):
        assert 1 <= len(task.obstacles) <= 3 and task.turns
        block = block_polygon("T", np.asarray(task.start[2:5]))
        assert not any(box(*ob).intersects(block) for ob in task.obstacles)
        env = PushEnv("T")
        for demo in expert_demos(task, 2):
            # replaying the demo's actions in the task reaches the goal at its last step
            env.reset(options=task.options())
            for action in demo.actions:
                _, reward, terminated, _, info = env.step(action)
            assert terminated and reward == 1.0 and info["is_success"]
