"""Environments. Importing this package registers the Push ids with Gymnasium:
``didi/PushT-v0``, ``didi/PushF-v0`` and ``didi/Push7-v0`` (300-step episodes), and
``didi/PushT-legacy-v0``: Push-T with the physics that recorded the human demonstrations
(Diffusion Policy's simulator: frictionless block, its centre of gravity and moment), in
which those demonstrations replay exactly.

``make`` is the one way didi builds an env: the Push ids, and Gymnasium's MuJoCo
locomotion ids (HalfCheetah/Hopper/Walker2d) wrapped to reset to a given state.
"""

from __future__ import annotations

import functools
from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt

from didi_cli.envs.locomotion import locomotion_name, make_locomotion, mujoco_available
from didi_cli.envs.push import PushEnv
from didi_cli.envs.shapes import (
    GOAL_POSE,
    SHAPES,
    SUCCESS_COVERAGE,
    block_polygon,
    centre_of_mass,
    coverage,
    coverage_of_poses,
    reward_from_coverage,
    shape_area,
)

__all__ = [
    "GOAL_POSE",
    "LEGACY_PUSHT_ID",
    "PUSH_ENV_IDS",
    "SHAPES",
    "SUCCESS_COVERAGE",
    "PushEnv",
    "action_bounds",
    "block_polygon",
    "centre_of_mass",
    "coverage",
    "coverage_of_poses",
    "locomotion_name",
    "make",
    "push_shape",
    "register_envs",
    "reward_from_coverage",
    "shape_area",
    "simulable",
]

MAX_EPISODE_STEPS = 300
PUSH_ENV_IDS: dict[str, str] = {
    "T": "didi/PushT-v0",
    "F": "didi/PushF-v0",
    "7": "didi/Push7-v0",
}
LEGACY_PUSHT_ID = "didi/PushT-legacy-v0"


def push_shape(env_id: str | None) -> str | None:
    """The block shape of a registered didi Push id ("T", "F", "7"), else None."""
    if not env_id or env_id not in gym.registry:
        return None
    spec = gym.spec(env_id)
    if not str(spec.entry_point).startswith("didi_cli.envs"):
        return None
    shape = spec.kwargs.get("shape")
    return str(shape) if shape else None


def make(env_id: str, render_mode: str | None = None, size: int = 192) -> Any:
    """The env ``env_id``; every didi env takes ``reset(options={"state": obs})``."""
    if locomotion_name(env_id) is not None and env_id in gym.registry:
        return make_locomotion(env_id, render_mode, size)
    if render_mode is not None and push_shape(env_id) is not None:
        return gym.make(env_id, render_mode=render_mode, render_size=size)
    return gym.make(env_id, render_mode=render_mode)


@functools.cache
def action_bounds(env_id: str) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The (low, high) corners of ``env_id``'s action space."""
    env = make(env_id)
    try:
        space = env.action_space
        return np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
    finally:
        env.close()


def simulable(env_id: str | None) -> bool:
    """Whether ``make(env_id)`` can work here (a known id, its physics installed)."""
    if not env_id or env_id not in gym.registry:
        return False
    return locomotion_name(env_id) is None or mujoco_available()


def register_envs() -> None:
    """Registers the Push ids; safe to call again (re-registering would only warn)."""
    ids: list[tuple[str, dict[str, object]]] = [
        (env_id, {"shape": shape}) for shape, env_id in PUSH_ENV_IDS.items()
    ]
    ids.append((LEGACY_PUSHT_ID, {"shape": "T", "legacy_physics": True}))
    for env_id, kwargs in ids:
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point="didi_cli.envs.push:PushEnv",
            max_episode_steps=MAX_EPISODE_STEPS,
            kwargs=kwargs,
        )


register_envs()
