"""Downstream Push tasks: random static obstacles and random goals, fixed by a seed.

A task starts from a push-mix start state (block near the centre, agent just outside the
circle it walks round) and asks for the block's centre of mass within ``goal_radius``
pixels of a goal: the start pushed 110-150 px one of the data's four ways (left, right,
up, down, tilted up to 10 degrees), so a library of the data's behaviours can reach it.
One to three static boxes stand in the workspace; they stop the agent as well as the
block, so they block some ways of walking round the block to the pushing side.

The expert knows the obstacles: it simulates the scripted pusher walking round either way
and keeps a way that reaches the goal. A task is kept only when the expert solves it, so
every task is solvable and has demonstrations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from shapely.geometry import Point, box

from didi_cli.data.generators.push_mix import (
    STRATEGIES,
    EpisodeRecord,
    PushMixConfig,
    run_episode,
    sample_start,
)
from didi_cli.envs import PUSH_ENV_IDS
from didi_cli.envs.push import AGENT_RADIUS, PushEnv
from didi_cli.envs.shapes import Box, block_polygon, com_world

GOAL_RADIUS = 30.0
_DISTANCE = (110.0, 150.0)
_TILT_DEG = 10.0
_OBSTACLES = (1, 3)
_OBSTACLE_SIZE = (25.0, 60.0)
_OBSTACLE_REACH = (80.0, 150.0)  # obstacle centre from the block's centre of mass


@dataclass(frozen=True)
class PushTask:
    shape: str
    index: int
    start: tuple[float, ...]
    goal_pose: tuple[float, float, float]
    obstacles: tuple[Box, ...]
    goal_radius: float = GOAL_RADIUS
    direction: tuple[float, float] = (1.0, 0.0)  # the expert's push direction
    distance: float = 0.0
    turns: tuple[float, ...] = field(default=())  # ways round that reach the goal

    @property
    def env_id(self) -> str:
        return PUSH_ENV_IDS[self.shape]

    def scene(self) -> dict[str, Any]:
        """The reset options that make the task, the start state aside: obstacles and goal."""
        return {
            "goal_pose": self.goal_pose,
            "obstacles": self.obstacles,
            "goal_radius": self.goal_radius,
        }

    def options(self) -> dict[str, Any]:
        """reset(options=...) of the task's episode."""
        return {**self.scene(), "state": np.asarray(self.start)}

    def to_json(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "start": list(self.start),
            "goal_pose": list(self.goal_pose),
            "obstacles": [list(o) for o in self.obstacles],
            "goal_radius": self.goal_radius,
        }


def push_tasks(shape: str, count: int = 50, seed: int = 0) -> list[PushTask]:
    """``count`` solvable tasks for a shape, the same for the same seed."""
    seeds = np.random.SeedSequence([seed, ord(shape)]).spawn(count)
    env = PushEnv(shape)
    tasks = []
    for i in range(count):
        rng = np.random.default_rng(seeds[i])
        while True:
            task = _draw(shape, i, rng)
            if task is None:
                continue
            turns = tuple(t for t in (1.0, -1.0) if _solves(env, task, t, noise=0.0, seed=0))
            if turns:
                tasks.append(replace(task, turns=turns))
                break
    env.close()
    return tasks


def expert_demos(task: PushTask, count: int, seed: int = 0) -> list[EpisodeRecord]:
    """``count`` successful expert episodes (1 px action noise, seeds in turn)."""
    env = PushEnv(task.shape)
    demos: list[EpisodeRecord] = []
    attempt = 0
    while len(demos) < count and attempt < 20 * count:
        turn = task.turns[attempt % len(task.turns)]
        record = _run(env, task, turn, noise=1.0, seed=seed + attempt)
        if _succeeded(record):
            demos.append(record)
        attempt += 1
    env.close()
    if len(demos) < count:
        raise RuntimeError(f"the expert solved task {task.index} only {len(demos)} times")
    return demos


def _draw(shape: str, index: int, rng: np.random.Generator) -> PushTask | None:
    start = sample_start(shape, rng, 25.0)
    base = np.asarray(STRATEGIES[int(rng.integers(len(STRATEGIES)))][1])
    tilt = math.radians(rng.uniform(-_TILT_DEG, _TILT_DEG))
    c, s = math.cos(tilt), math.sin(tilt)
    u = np.array([c * base[0] - s * base[1], s * base[0] + c * base[1]])
    distance = float(rng.uniform(*_DISTANCE))
    goal = start[2:5].copy()
    goal[:2] += distance * u  # a pure translation moves the centre of mass the same way
    goal_com = com_world(shape, goal)
    if not ((goal_com >= 90.0).all() and (goal_com <= 422.0).all()):
        return None
    keep_clear = [
        block_polygon(shape, start[2:5]).buffer(15.0),
        block_polygon(shape, goal).buffer(15.0),
        Point(start[0], start[1]).buffer(AGENT_RADIUS + 10.0),
    ]
    obstacles: list[Box] = []
    start_com = com_world(shape, start[2:5])
    for _ in range(int(rng.integers(_OBSTACLES[0], _OBSTACLES[1] + 1))):
        for _try in range(100):  # near the block, where the agent walks round it
            w, h = rng.uniform(*_OBSTACLE_SIZE, size=2)
            bearing, reach = rng.uniform(-math.pi, math.pi), rng.uniform(*_OBSTACLE_REACH)
            cx, cy = start_com + reach * np.array([math.cos(bearing), math.sin(bearing)])
            x, y = (
                float(np.clip(cx - w / 2, 10.0, 502.0 - w)),
                float(np.clip(cy - h / 2, 10.0, 502.0 - h)),
            )
            candidate = (x, y, float(x + w), float(y + h))
            if not any(box(*candidate).intersects(g) for g in keep_clear):
                obstacles.append(candidate)
                break
    return PushTask(
        shape,
        index,
        tuple(float(v) for v in start),
        (float(goal[0]), float(goal[1]), float(goal[2])),
        tuple(obstacles),
        direction=(float(u[0]), float(u[1])),
        distance=distance,
    )


def _run(env: PushEnv, task: PushTask, turn: float, *, noise: float, seed: int) -> EpisodeRecord:
    config = PushMixConfig.model_validate(
        {"shape": task.shape, "action_noise": noise, "max_steps": 300}
    )
    return run_episode(
        env,
        0,
        np.asarray(task.start),
        np.random.default_rng(seed),
        config,
        aim=(np.asarray(task.direction), task.distance + task.goal_radius),
        turn=turn,
        options=task.scene(),
    )


def _solves(env: PushEnv, task: PushTask, turn: float, *, noise: float, seed: int) -> bool:
    return _succeeded(_run(env, task, turn, noise=noise, seed=seed))


def _succeeded(record: EpisodeRecord) -> bool:
    """The episode ended on the task's sparse success reward."""
    return bool(record.rewards.size and record.rewards[-1] > 0)
