"""Franka Kitchen data in ``didi/FrankaKitchen-v1``'s layout, and how well the env replays it.

D4RL's kitchen files (kitchen-complete-v0, kitchen-partial-v0, kitchen-mixed-v0) hold 60
numbers a step: the model's 30 positions (robot 9, objects 21) and a goal block of 30.
didi's observation (envs/kitchen.py: robot qpos 9, robot qvel 9, object qpos 21, object
qvel 20) takes the positions as they are and leaves the goal block out: the seven tasks'
goals are fixed, so it says nothing a state does not.

D4RL recorded no velocities. They are estimated per episode by backward differences of
consecutive positions, the velocity a state has on arrival:

    qvel[t] = (qpos[t] - qpos[t-1]) / 0.08 s (the env's step),    qvel[0] = 0

where ``mj_differentiatePos`` takes the difference, turning the kettle's free-joint
quaternion into an angular velocity.
The first state of an episode gets 0, the velocity at reset. On the env's own rollouts of
smooth random actions the backward difference is closer to the true velocity than the
forward, central or second-order backward ones. Its error is mostly the robot's (0.06
rad/s on average, 0.4 at most: the joints' position servo does not hold one velocity
through a step); the objects' is about 1e-5 while nothing touches them, but up to 0.7
where the arm knocks the kettle, as a contact changes a velocity within a step. A
one-step rollout from a state with it lands within 1e-3 on average (0.02 at most) of the
one from the true velocity, against 3e-3 (0.03) from zero velocity.
tests/data/test_kitchen_import.py checks these bounds.

Minari's ``D4RL/kitchen/*-v2`` datasets hold the env's own 59-number observation
(minari.py keeps it and drops the goal dicts), and pass through unchanged.

``replay_error`` says how closely an env reproduces a dataset: each episode's actions
stepped from its first state, against its recorded states. scripts/replay_kitchen.py runs
it on a dataset.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import numpy.typing as npt

from didi_cli.data.episodes import Episodes
from didi_cli.data.imported import Imported
from didi_cli.envs.kitchen import (
    KITCHEN_ID,
    NQ,
    OBS_DIM,
    STEP_SECONDS,
    is_kitchen,
    make_kitchen_env,
    observation_of,
    state_of,
)
from didi_cli.errors import DataError

D4RL_GOAL_DIM = 30
D4RL_OBS_DIM = NQ + D4RL_GOAL_DIM  # positions, then the goal block


def kitchen_layout(imported: Imported, env_id: str | None) -> Imported:
    """``imported`` in ``didi/FrankaKitchen-v1``'s layout when ``env_id`` is Kitchen: D4RL's
    60 numbers a step converted, the env's own 59 kept; other envs' data unchanged."""
    if not is_kitchen(env_id):
        return imported
    episodes = imported.episodes
    width = episodes.obs_dim
    if width == OBS_DIM:
        return imported
    if width != D4RL_OBS_DIM:
        raise DataError(
            f"Kitchen observations have {D4RL_OBS_DIM} numbers (D4RL: positions and goal) or "
            f"{OBS_DIM} ({KITCHEN_ID}'s own); this data has {width}",
            hint="check that the file is a Kitchen dataset, or name its simulator with --env",
        )
    qpos = episodes.observations[:, :NQ].astype(np.float64)
    qvel = estimate_velocities(qpos, episodes.episode_starts)
    observations = observation_of(qpos, qvel).astype(np.float32)
    imported.notes["observations"] = (
        f"D4RL's {D4RL_OBS_DIM} numbers a step in {KITCHEN_ID}'s {OBS_DIM}: the {NQ} positions "
        f"kept, the {D4RL_GOAL_DIM}-number goal block dropped (the tasks' goals are fixed), "
        "velocities estimated by backward differences of positions (0 at an episode's start)"
    )
    return replace(imported, episodes=replace(episodes, observations=observations, rows=None))


def estimate_velocities(
    qpos: npt.ArrayLike, episode_starts: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """(N, 29) Kitchen velocities from positions (N, 30) by backward differences within each
    episode (episodes start at ``episode_starts``); 0 at each start."""
    import mujoco

    positions = np.ascontiguousarray(qpos, dtype=np.float64)
    model = _kitchen_model()
    qvel = np.zeros((len(positions), model.nv))
    first = np.zeros(len(positions), dtype=bool)
    first[np.asarray(episode_starts, dtype=np.int64)] = True
    for t in np.flatnonzero(~first):
        mujoco.mj_differentiatePos(model, qvel[t], STEP_SECONDS, positions[t - 1], positions[t])
    return qvel


def _kitchen_model() -> Any:
    """The env's own MuJoCo model (its joint types say where the quaternion is)."""
    env = make_kitchen_env()
    try:
        return env.kitchen.robot_env.model
    finally:
        env.close()


def replay_error(
    env_id: str, episodes: Episodes, max_episodes: int | None = None
) -> npt.NDArray[np.float64]:
    """(E,) per episode: the largest difference between a recorded state and where the env
    puts it when the episode's actions are stepped from its first recorded state (that one
    included, so a reset that lands elsewhere shows). Kitchen compares the 30 positions
    (radians and metres); other envs the whole observation. ``max_episodes``: only the
    first ones."""
    from didi_cli.envs import make

    env = make(env_id)
    base = env.unwrapped  # no time limit: a dataset's episode may run longer than the env's
    kitchen = is_kitchen(env_id)

    def positions(obs: npt.ArrayLike) -> npt.NDArray[np.float64]:
        return state_of(obs)[0] if kitchen else np.asarray(obs, dtype=np.float64)

    errors = []
    try:
        for span in episodes.episode_slices()[:max_episodes]:
            recorded = positions(episodes.observations[span])
            got, _ = base.reset(options={"state": episodes.observations[span.start]})
            reached = [positions(got)]
            for action in episodes.actions[span][:-1]:  # the last one's outcome is unrecorded
                got, *_ = base.step(action)
                reached.append(positions(got))
            errors.append(float(np.abs(np.asarray(reached) - recorded).max()))
    finally:
        env.close()
    return np.asarray(errors, dtype=np.float64)
