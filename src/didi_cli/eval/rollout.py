"""Closed-loop rollouts: a behaviour's controller acting in a batch of episodes."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any

import numpy as np
import numpy.typing as npt
from pydantic import Field

from didi_cli.errors import UsageError
from didi_cli.skills.controller import Controller, Planning

# every closed-loop command's ``--set replan_every``: None executes the skills' own chunk
ReplanEvery = Annotated[
    int | None, Field(gt=0, description="actions executed per plan (default: the skills' own)")
]


@dataclass
class Rollouts:
    """Episodes of one skill, padded to the longest: observations (N, T+1, obs_dim)."""

    observations: npt.NDArray[np.float64]
    actions: npt.NDArray[np.float64]
    rewards: npt.NDArray[np.float64]
    lengths: npt.NDArray[np.int64]
    success: npt.NDArray[np.bool_]
    final_info: list[dict[str, Any]]

    @property
    def returns(self) -> npt.NDArray[np.float64]:
        return self.rewards.sum(axis=1)


def make_env(env_id: str) -> Any:
    from didi_cli.envs import make

    return make(env_id)


def can_simulate(env_id: str | None) -> bool:
    from didi_cli.envs import simulable

    return simulable(env_id)


def episode_limit(env_id: str) -> int:
    """The env's own episode length (300 where it sets none)."""
    import gymnasium as gym

    import didi_cli.envs  # noqa: F401

    return int(gym.spec(env_id).max_episode_steps or 300)


def require_simulator(env_id: str | None, dataset_ref: str, why: str) -> str:
    """``env_id`` if it can be simulated, else a usage error saying ``why`` it must be."""
    from didi_cli.envs import locomotion_name, simulable

    if env_id is not None and locomotion_name(env_id) is not None and not simulable(env_id):
        from didi_cli.envs.locomotion import INSTALL_HINT

        raise UsageError(f"{why}, and {env_id} needs the mujoco package", hint=INSTALL_HINT)
    if env_id is None or not can_simulate(env_id):
        raise UsageError(
            f"{dataset_ref} has no simulator (env {env_id or 'none'})",
            hint=f"{why}: use skills trained on a dataset with an env",
        )
    return env_id


def rollout(
    behaviour: Planning,
    skill: Any,
    env_id: str,
    starts: npt.NDArray[np.floating] | None = None,
    *,
    episodes: int | None = None,
    max_steps: int | None = None,
    seed: int = 0,
    options: list[dict[str, Any]] | None = None,
    noise: npt.NDArray[np.floating] | None = None,
    replan_every: int | None = None,
) -> Rollouts:
    """One episode per start state, all stepped together through one ``Controller`` so the
    behaviour plans batched.

    ``starts``: the states the episodes start from exactly; None: ``episodes`` episodes
    from the env's own random reset, seeded ``seed``, ``seed + 1``, ... (the same starts
    for every behaviour). ``skill``: an index or skill vector for the whole episode, an
    (episodes, K) array of one vector per episode, or a function of the step t that
    returns one of these (a schedule: stitching switches skills mid-episode). ``options``:
    extra reset options per episode (a downstream task's obstacles and goal). ``noise``:
    (episodes, steps, act_dim) added to the actions (exploration), clipped to the action
    space. ``replan_every``: actions executed per plan (default: the behaviour's own).
    """
    if starts is None and episodes is None:
        raise ValueError("rollout needs start states or a number of episodes")
    n = len(starts) if starts is not None else int(episodes or 0)
    envs = [make_env(env_id) for _ in range(n)]
    limit = max_steps or episode_limit(env_id)
    first = []
    for i, env in enumerate(envs):
        extra = dict(options[i]) if options is not None else {}
        if starts is not None:
            extra["state"] = np.asarray(starts[i], dtype=np.float64)
        o, _ = env.reset(seed=seed + i, options=extra or None)
        first.append(o)
    obs_dim = len(first[0])
    act_dim = int(np.prod(envs[0].action_space.shape))
    all_obs = np.zeros((n, limit + 1, obs_dim))
    all_act = np.zeros((n, limit, act_dim))
    rewards = np.zeros((n, limit))
    lengths = np.zeros(n, dtype=np.int64)
    success = np.zeros(n, dtype=bool)
    infos: list[dict[str, Any]] = [{} for _ in range(n)]
    all_obs[:, 0] = np.stack(first)
    alive = np.ones(n, dtype=bool)
    low, high = envs[0].action_space.low, envs[0].action_space.high
    initial = skill(0) if callable(skill) else skill
    controller = Controller(
        behaviour,
        initial,
        execute=behaviour.execute if replan_every is None else replan_every,
        low=low,
        high=high,
    )
    for t in range(limit):
        if not alive.any():
            break
        if callable(skill):
            controller.skill = skill(t)
        # every row is planned for (finished ones from their last state) so that the
        # plan of each episode depends only on its own states
        actions = controller.act(all_obs[:, t])
        if noise is not None:
            actions = np.clip(actions + noise[:, t], low, high)
        held = ~alive  # finished before this step: they hold their last state
        for i in np.flatnonzero(alive).tolist():
            o, r, terminated, truncated, info = envs[i].step(actions[i])
            all_act[i, t], all_obs[i, t + 1], rewards[i, t] = actions[i], o, r
            lengths[i] = t + 1
            success[i] |= bool(info.get("is_success", False))
            infos[i] = info
            if terminated or truncated:
                alive[i] = False
        all_obs[held, t + 1] = all_obs[held, t]
    for i in range(n):  # after the last live episode ended
        all_obs[i, lengths[i] + 1 :] = all_obs[i, lengths[i]]
    for env in envs:
        env.close()
    return Rollouts(all_obs, all_act, rewards, lengths, success, infos)
