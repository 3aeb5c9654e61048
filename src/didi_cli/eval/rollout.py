"""Closed-loop rollouts: re-plan every step, execute the first action."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from didi_cli.errors import UsageError


class Planner(Protocol):
    obs_dim: int
    act_dim: int
    horizon: int

    def plan_batch(self, obs: npt.ArrayLike, skill: Any) -> npt.NDArray[np.float32]: ...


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
    planner: Planner,
    skill: Any,
    env_id: str,
    starts: npt.NDArray[np.floating],
    *,
    max_steps: int | None = None,
    seed: int = 0,
    options: list[dict[str, Any]] | None = None,
    noise: npt.NDArray[np.floating] | None = None,
    replan_every: int = 1,
) -> Rollouts:
    """One episode per start state, all stepped together so the planner runs batched.

    ``skill``: an index or skill vector for the whole episode, an (episodes, K) array of
    one vector per episode, or a function of the step t that returns one of these (a
    schedule: stitching switches skills mid-episode). ``options``: extra reset options per
    episode (a downstream task's obstacles and goal). ``noise``: (episodes, steps,
    act_dim) added to the planner's actions (exploration). ``replan_every``: plan every
    that many steps and execute the plan's actions in between (1: re-plan every step and
    execute the first action only).
    """
    if not 1 <= replan_every <= planner.horizon:
        raise UsageError(
            f"replan_every {replan_every} is outside 1..{planner.horizon} (the plan's length)",
            hint="execute at most a whole plan between plans",
        )
    envs = [make_env(env_id) for _ in range(len(starts))]
    limit = max_steps or episode_limit(env_id)
    obs = []
    for i, (env, start) in enumerate(zip(envs, starts, strict=True)):
        extra = options[i] if options is not None else {}
        state = np.asarray(start, dtype=np.float64)
        o, _ = env.reset(seed=seed + i, options={**extra, "state": state})
        obs.append(o)
    n, obs_dim = len(envs), len(obs[0])
    act_dim = int(np.prod(envs[0].action_space.shape))
    all_obs = np.zeros((n, limit + 1, obs_dim))
    all_act = np.zeros((n, limit, act_dim))
    rewards = np.zeros((n, limit))
    lengths = np.zeros(n, dtype=np.int64)
    success = np.zeros(n, dtype=bool)
    infos: list[dict[str, Any]] = [{} for _ in range(n)]
    all_obs[:, 0] = np.stack(obs)
    alive = np.ones(n, dtype=bool)
    plans = np.zeros((n, replan_every, act_dim), dtype=np.float32)
    offset, previous = -1, skill  # steps since the last plan, the skill it was made for
    low, high = envs[0].action_space.low, envs[0].action_space.high
    for t in range(limit):
        idx = np.flatnonzero(alive)
        if idx.size == 0:
            break
        current = skill(t) if callable(skill) else skill
        switched = t > 0 and not np.array_equal(current, previous)
        offset = 0 if switched else offset + 1  # a switch of skill starts a fresh plan
        previous = current
        if offset % replan_every == 0:
            offset = 0
            z = current[idx] if isinstance(current, np.ndarray) and current.ndim == 2 else current
            plans[idx] = planner.plan_batch(all_obs[idx, t], z)[:, :replan_every, obs_dim:]
        actions = plans[idx, offset].astype(np.float64)
        if noise is not None:  # record what the env executes: inside the action space
            actions = np.clip(actions + noise[idx, t], low, high)
        for row, i in enumerate(idx.tolist()):
            o, r, terminated, truncated, info = envs[i].step(actions[row])
            all_act[i, t], all_obs[i, t + 1], rewards[i, t] = actions[row], o, r
            lengths[i] = t + 1
            success[i] |= bool(info.get("is_success", False))
            infos[i] = info
            if terminated or truncated:
                alive[i] = False
    for i in range(n):  # pad finished episodes with their last state
        all_obs[i, lengths[i] + 1 :] = all_obs[i, lengths[i]]
    for env in envs:
        env.close()
    return Rollouts(all_obs, all_act, rewards, lengths, success, infos)
