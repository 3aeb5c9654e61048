"""Closed-loop execution: how a behaviour acts in an environment, step after step.

A plan is made from the current observation and its first ``execute`` actions are
executed before the next plan (receding horizon; 1 re-plans every step); a behaviour
that reads earlier observations (``history``) gets them from here. Actions leave clipped
to the action space. ``didi evaluate``, ``stitch``, ``interpolate`` and
``finetune`` all act through this object, so a hand-written loop over it behaves as they
measure.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import numpy.typing as npt

from didi_cli.errors import UsageError

Array = npt.NDArray[np.float64]


class Planning(Protocol):
    """What a controller needs of a behaviour (``didi_cli.skills.Behaviour`` has it)."""

    obs_dim: int
    horizon: int
    execute: int  # actions of each plan executed before the next, by default
    history: int  # observations a plan reads: the current and history - 1 before it

    def plan_batch(
        self, obs: npt.ArrayLike, skill: int | npt.ArrayLike, past: npt.ArrayLike | None = None
    ) -> npt.NDArray[np.float32]: ...


class Controller:
    """Acts for one skill (or skill vector) from raw observations; ``reset()`` between
    episodes. Batched: ``act`` takes (obs_dim,) or (B, obs_dim), one row per episode, all
    stepped together.

        controller = skills.controller(skill=2)
        obs, _ = env.reset(seed=0)
        controller.reset()
        while True:
            obs, reward, terminated, truncated, info = env.step(controller.act(obs))
            if terminated or truncated:
                break
    """

    def __init__(
        self,
        behaviour: Planning,
        skill: int | npt.ArrayLike = 0,
        *,
        execute: int = 1,
        low: npt.ArrayLike | None = None,
        high: npt.ArrayLike | None = None,
    ) -> None:
        if not 1 <= execute <= behaviour.horizon:
            raise UsageError(
                f"execute {execute} is outside 1..{behaviour.horizon} (the plan's length)",
                hint="execute at most a whole plan between plans",
            )
        self.behaviour, self.execute = behaviour, int(execute)
        self.low = None if low is None else np.asarray(low, dtype=np.float64)
        self.high = None if high is None else np.asarray(high, dtype=np.float64)
        self._skill: int | npt.ArrayLike = skill
        self._plan: Array | None = None  # (B, execute, act_dim): the actions still to run
        self._next = 0  # the row of the plan the next act executes
        self._seen: Array | None = None  # (B, history - 1, obs_dim): the last observations

    @property
    def skill(self) -> int | npt.ArrayLike:
        return self._skill

    @skill.setter
    def skill(self, skill: int | npt.ArrayLike) -> None:
        """A new skill (stitching) starts a fresh plan at the next step."""
        if not _same(skill, self._skill):
            self._skill, self._plan = skill, None

    def reset(self) -> None:
        """A new episode: the plan in progress and the observations seen are forgotten."""
        self._plan, self._seen = None, None

    def act(self, obs: npt.ArrayLike) -> Array:
        """The next action (act_dim,) or (B, act_dim), raw units, inside the action space."""
        o = np.asarray(obs, dtype=np.float64)
        rows = o.reshape(-1, o.shape[-1])
        keep = self.behaviour.history - 1
        if self._seen is None or len(self._seen) != len(rows):  # an episode's first step
            self._seen = np.repeat(rows[:, None], keep, axis=1)
        if self._plan is None or self._next >= self.execute or len(self._plan) != len(rows):
            past = self._seen if keep > 0 else None
            segment = self.behaviour.plan_batch(rows, self._skill, past)
            self._plan = segment[:, : self.execute, self.behaviour.obs_dim :].astype(np.float64)
            self._next = 0
        action = self._plan[:, self._next]
        self._next += 1
        if keep > 0:
            self._seen = np.concatenate([self._seen[:, 1:], rows[:, None]], axis=1)
        if self.low is not None and self.high is not None:
            action = np.clip(action, self.low, self.high)
        return action[0] if o.ndim == 1 else action


def _same(a: int | npt.ArrayLike, b: int | npt.ArrayLike) -> bool:
    a_arr, b_arr = np.asarray(a), np.asarray(b)
    return a_arr.shape == b_arr.shape and bool(np.array_equal(a_arr, b_arr))
