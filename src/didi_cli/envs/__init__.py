"""Environments. Importing this package registers the Push ids with Gymnasium:
``didi/PushT-v0``, ``didi/PushF-v0`` and ``didi/Push7-v0`` (300-step episodes), and
``didi/PushT-legacy-v0``: Push-T with the physics that recorded the human demonstrations
(Diffusion Policy's simulator: frictionless block, its centre of gravity and moment), in
which those demonstrations replay exactly.

``didi/FrankaKitchen-v1``: Gymnasium Robotics' Franka Kitchen, flat and state-resettable
(envs/kitchen.py; making it needs the kitchen extra).

It also registers ``didi/HalfCheetah-v4``, ``didi/Hopper-v4``, ``didi/Walker2d-v4`` (and
their ``-v5``): Gymnasium's MuJoCo walkers wrapped to reset to a given state (registering
needs no mujoco; making one does).

``make`` is the one way didi builds an env: the ids above, and Gymnasium's own locomotion
ids (``HalfCheetah-v4``, as datasets.toml names them), which it builds as didi's.
Every id registered here passes Gymnasium's ``check_env``.
"""

from __future__ import annotations

import functools
from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt

from didi_cli.envs.kitchen import (
    EPISODE_STEPS,
    KITCHEN_ID,
    TASKS,
    is_kitchen,
    kitchen_available,
)
from didi_cli.envs.locomotion import (
    LOCOMOTION_IDS,
    didi_locomotion_id,
    locomotion_name,
    make_locomotion,
    mujoco_available,
)
from didi_cli.envs.locomotion import state_observation as locomotion_state_observation
from didi_cli.envs.push import PushEnv
from didi_cli.envs.push import state_observation as push_state_observation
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
    "KITCHEN_ID",
    "LEGACY_PUSHT_ID",
    "LOCOMOTION_IDS",
    "PUSH_ENV_IDS",
    "SHAPES",
    "SUCCESS_COVERAGE",
    "TASKS",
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
    "registered_ids",
    "reward_from_coverage",
    "shape_area",
    "simulable",
    "starts_at",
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
        return make_locomotion(env_id, render_mode, size)  # Gymnasium's ids as didi's
    if render_mode is not None and push_shape(env_id) is not None:
        return gym.make(env_id, render_mode=render_mode, render_size=size)
    if is_kitchen(env_id):
        if render_mode is None:
            return gym.make(KITCHEN_ID)
        return gym.make(KITCHEN_ID, render_mode=render_mode, width=size, height=size)
    # render_mode only when asked: an env without rendering need not take the argument
    return gym.make(env_id) if render_mode is None else gym.make(env_id, render_mode=render_mode)


@functools.cache
def action_bounds(env_id: str) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The (low, high) corners of ``env_id``'s action space."""
    env = make(env_id)
    try:
        space = env.action_space
        return np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
    finally:
        env.close()


def starts_at(env_id: str, state: npt.ArrayLike, obs: npt.ArrayLike) -> bool:
    """Whether ``obs``, what ``reset(options={"state": state})`` returned, is that state:
    up to what the env's observation does to a state (Push clips it to the workspace and
    wraps the angle; Hopper and Walker2d clip velocities to +-10) and float rounding.
    An env that ignores the option starts elsewhere (by far more than this tolerance)."""
    got = np.asarray(obs, dtype=np.float64).reshape(-1)
    want = np.asarray(state, dtype=np.float64).reshape(-1)
    if got.shape != want.shape:
        return False
    if push_shape(env_id) is not None:
        want = push_state_observation(want)
        turn = (got[4] - want[4] + np.pi) % (2 * np.pi) - np.pi  # 2pi - eps is 0 + eps
        return bool(np.allclose(got[:4], want[:4], rtol=0, atol=1e-6) and abs(turn) <= 1e-6)
    if locomotion_name(env_id) is not None:
        want = locomotion_state_observation(env_id, want)
    # float32 observations round a float64 state at about 1e-7 relative
    return bool(np.allclose(got, want, rtol=1e-6, atol=1e-6))


def simulable(env_id: str | None) -> bool:
    """Whether ``make(env_id)`` can work here (a known id, its physics installed)."""
    if not env_id or env_id not in gym.registry:
        return False
    if is_kitchen(env_id):
        return kitchen_available()
    if locomotion_name(env_id) is None:
        return True
    return didi_locomotion_id(env_id) in LOCOMOTION_IDS and mujoco_available()


def default_execute(env_id: str | None, horizon: int) -> int:
    """The planned actions a controller executes between plans unless told: the whole plan
    where an action is a target the body holds between plans (Push's agent, Kitchen's arm:
    replanned every step their plans stall), one where it is a torque on a body that needs
    feedback every step (the locomotion walkers: whole plans run open loop stop them)."""
    return 1 if env_id and locomotion_name(env_id) is not None else horizon


def register_envs() -> None:
    """Registers didi's ids; safe to call again (re-registering would only warn)."""
    push: list[tuple[str, dict[str, object]]] = [
        (env_id, {"shape": shape}) for shape, env_id in PUSH_ENV_IDS.items()
    ]
    push.append((LEGACY_PUSHT_ID, {"shape": "T", "legacy_physics": True}))
    for env_id, kwargs in push:
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point="didi_cli.envs.push:PushEnv",
                max_episode_steps=MAX_EPISODE_STEPS,
                kwargs=kwargs,
            )
    for env_id, base in LOCOMOTION_IDS.items():
        if env_id not in gym.registry:
            spec = gym.spec(base)  # its episode length and threshold, as Gymnasium's own
            gym.register(
                id=env_id,
                entry_point="didi_cli.envs.locomotion:state_reset_env",
                max_episode_steps=spec.max_episode_steps,
                reward_threshold=spec.reward_threshold,
                kwargs={"base": base},
            )

    if KITCHEN_ID not in gym.registry:
        gym.register(
            id=KITCHEN_ID,
            entry_point="didi_cli.envs.kitchen:make_kitchen_env",
            max_episode_steps=EPISODE_STEPS,
        )


def registered_ids() -> list[str]:
    """Every id didi registers with Gymnasium."""
    return [*PUSH_ENV_IDS.values(), LEGACY_PUSHT_ID, *LOCOMOTION_IDS, KITCHEN_ID]


register_envs()
