"""Closed-loop rollouts: a behaviour's controller acting in a batch of episodes.

The episodes' envs step in a loop in this process by default, or through a Gymnasium
vector env (``vector="sync"`` or ``"async"``), with the same episodes either way. The loop
is the default because it measured fastest for Push (results/runtime.md); async pays only
where an env step costs more than a worker's pipe round trip.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Annotated, Any, Literal

import gymnasium as gym
import numpy as np
import numpy.typing as npt
from pydantic import Field

from didi_cli.errors import StateResetError, UsageError
from didi_cli.progress import phase
from didi_cli.skills.controller import Controller, Planning

# every closed-loop command's ``--set replan_every``: None executes the skills' own chunk
ReplanEvery = Annotated[
    int | None, Field(gt=0, description="actions executed per plan (default: the skills' own)")
]
# how a rollout steps its envs: a loop over single envs, or a Gymnasium vector env
VectorMode = Literal["none", "sync", "async"]
# one step of every episode: observations, rewards, ended, infos
Step = tuple[
    npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.bool_], list[dict[str, Any]]
]
_BOX = "closed-loop control acts in a Box action space (continuous actions)"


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


class _EpisodeReset(gym.Wrapper[Any, Any, Any, Any]):
    """Resets with its own episode's options: a vector env hands all its envs the same
    ``options``, and each episode has its own start state (and task scene)."""

    def __init__(self, env: gym.Env[Any, Any], options: dict[str, Any]) -> None:
        super().__init__(env)
        self.episode_options = options

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        merged = {**self.episode_options, **(options or {})}
        return self.env.reset(seed=seed, options=merged or None)


def _episode_env(env_id: str, options: dict[str, Any]) -> gym.Env[Any, Any]:
    return _EpisodeReset(make_env(env_id), options)


def _row_info(infos: dict[str, Any], i: int) -> dict[str, Any]:
    """Env ``i``'s own info dict out of a vector env's batched one (``_key`` masks)."""
    row: dict[str, Any] = {}
    for key, value in infos.items():
        mask = infos.get(f"_{key}")
        if key.startswith("_") or (mask is not None and not mask[i]):
            continue
        row[key] = _row_info(value, i) if isinstance(value, dict) else value[i]
    return row


class _Episodes:
    """n episodes stepped together: one env each stepped in a loop ("none"), or through a
    Gymnasium vector env ("sync"; "async": a worker process per episode)."""

    def __init__(self, env_id: str, options: list[dict[str, Any]], vector: VectorMode) -> None:
        fns = [functools.partial(_episode_env, env_id, o) for o in options]
        # a vector env steps every env: one whose episode ended resets (to its own start
        # again) and runs on, its results dropped, until the last episode ends
        mode = gym.vector.AutoresetMode.NEXT_STEP
        self.envs: list[gym.Env[Any, Any]] = []
        self.vec: gym.vector.VectorEnv[Any, Any, Any] | None = None
        if vector not in ("none", "sync", "async"):
            raise UsageError(f"unknown vector mode {vector!r}", hint="use none, sync or async")
        if vector == "none":
            self.envs = [fn() for fn in fns]
            space = self.envs[0].action_space
        else:
            kind = gym.vector.SyncVectorEnv if vector == "sync" else gym.vector.AsyncVectorEnv
            self.vec = kind(fns, autoreset_mode=mode)
            space = self.vec.single_action_space
        if not isinstance(space, gym.spaces.Box):
            self.close()
            raise UsageError(f"{env_id} has a {type(space).__name__} action space", hint=_BOX)
        self.action_space = space
        self.obs_shape: tuple[int, ...] = ()

    def reset(self, seed: int) -> npt.NDArray[np.float64]:
        """(n, obs_dim): episode i reset with seed ``seed + i`` and its own options."""
        if self.vec is not None:
            first = np.asarray(self.vec.reset(seed=seed)[0], dtype=np.float64)
        else:
            first = np.stack([env.reset(seed=seed + i)[0] for i, env in enumerate(self.envs)])
        self.obs_shape = first.shape[1:]
        return first

    def step(self, actions: npt.NDArray[np.float64], alive: npt.NDArray[np.bool_]) -> Step:
        """(obs, rewards, ended, infos) per episode; rows of episodes not ``alive`` are
        meaningless (the loop over single envs does not step them)."""
        if self.vec is not None:
            obs, rewards, terminated, truncated, infos = self.vec.step(actions)
            rows = [_row_info(infos, i) if alive[i] else {} for i in range(len(alive))]
            return np.asarray(obs), np.asarray(rewards), terminated | truncated, rows
        n = len(alive)
        obs = np.zeros((n, *self.obs_shape))
        rewards, ended, rows = np.zeros(n), np.ones(n, dtype=bool), [{} for _ in range(n)]
        for i in np.flatnonzero(alive).tolist():
            o, r, terminated, truncated, rows[i] = self.envs[i].step(actions[i])
            obs[i], rewards[i], ended[i] = o, r, terminated or truncated
        return obs, rewards, ended, rows

    def close(self) -> None:
        if self.vec is not None:
            self.vec.close()
        for env in self.envs:
            env.close()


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
    vector: VectorMode = "none",
) -> Rollouts:
    """One episode per start state, all stepped together through one ``Controller`` so the
    behaviour plans batched.

    ``starts``: the states the episodes start from exactly (an env that starts elsewhere
    is refused: ``StateResetError``); None: ``episodes`` episodes from the env's own random
    reset, seeded ``seed``, ``seed + 1``, ... (the same starts for every behaviour).
    ``skill``: an index or skill vector for the whole episode, an (episodes, K) array of
    one vector per episode, or a function of the step t that returns one of these (a
    schedule: stitching switches skills mid-episode). ``options``: extra reset options per
    episode (a downstream task's obstacles and goal). ``noise``: (episodes, steps,
    act_dim) added to the actions (exploration), clipped to the action space.
    ``replan_every``: actions executed per plan (default: the behaviour's own).
    ``vector``: how the envs are stepped ("none", "sync", "async"); the episodes are the
    same whichever (benchmarks/rollout_vector.py measures their speed).
    """
    if starts is None and episodes is None:
        raise ValueError("rollout needs start states or a number of episodes")
    n = len(starts) if starts is not None else int(episodes or 0)
    per_episode = [dict(options[i]) if options is not None else {} for i in range(n)]
    if starts is not None:
        for extra, start in zip(per_episode, starts, strict=True):
            extra["state"] = np.asarray(start, dtype=np.float64)
    envs = _Episodes(env_id, per_episode, vector)
    try:
        return _run(envs, behaviour, skill, env_id, starts, max_steps, seed, noise, replan_every)
    finally:
        envs.close()


def _run(
    envs: _Episodes,
    behaviour: Planning,
    skill: Any,
    env_id: str,
    starts: npt.NDArray[np.floating] | None,
    max_steps: int | None,
    seed: int,
    noise: npt.NDArray[np.floating] | None,
    replan_every: int | None,
) -> Rollouts:
    first = envs.reset(seed)
    if starts is not None:
        _check_starts(env_id, np.asarray(starts, dtype=np.float64), first)
    n, obs_dim = first.shape
    limit = max_steps or episode_limit(env_id)
    act_dim = int(np.prod(envs.action_space.shape))
    all_obs = np.zeros((n, limit + 1, obs_dim))
    all_act = np.zeros((n, limit, act_dim))
    rewards = np.zeros((n, limit))
    lengths = np.zeros(n, dtype=np.int64)
    success = np.zeros(n, dtype=bool)
    infos: list[dict[str, Any]] = [{} for _ in range(n)]
    all_obs[:, 0] = first
    alive = np.ones(n, dtype=bool)
    low, high = envs.action_space.low, envs.action_space.high
    initial = skill(0) if callable(skill) else skill
    controller = Controller(
        behaviour,
        initial,
        execute=behaviour.execute if replan_every is None else replan_every,
        low=low,
        high=high,
    )
    with phase(f"closed loop, {n} episodes", limit, unit="steps") as advance:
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
            obs, reward, ended, step_infos = envs.step(actions, alive)
            live = np.flatnonzero(alive)
            all_act[live, t], all_obs[live, t + 1], rewards[live, t] = (
                actions[live],
                obs[live],
                reward[live],
            )
            lengths[live] = t + 1
            for i in live.tolist():
                success[i] |= bool(step_infos[i].get("is_success", False))
                infos[i] = step_infos[i]
            held = ~alive  # finished before this step: they hold their last state
            all_obs[held, t + 1] = all_obs[held, t]
            alive &= ~ended
            advance(t + 1)
    for i in range(n):  # after the last live episode ended
        all_obs[i, lengths[i] + 1 :] = all_obs[i, lengths[i]]
    return Rollouts(all_obs, all_act, rewards, lengths, success, infos)


def _check_starts(
    env_id: str, starts: npt.NDArray[np.float64], first: npt.NDArray[np.float64]
) -> None:
    from didi_cli.envs import starts_at

    for i, (state, obs) in enumerate(zip(starts, first, strict=True)):
        if not starts_at(env_id, state, obs):
            with np.printoptions(precision=4, suppress=True, threshold=8, linewidth=10**6):
                raise StateResetError(
                    f"{env_id} ignored reset(options={{'state': ...}}): episode {i} started "
                    f"at {obs}, not at the requested {state}",
                    hint="rollouts from given states need an env whose reset takes "
                    "options={'state': obs}, as didi's Push and locomotion ids do",
                )
