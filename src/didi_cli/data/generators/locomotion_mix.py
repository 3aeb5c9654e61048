"""Label-free MuJoCo locomotion data from several behaviour policies the generator trains
itself, briefly and online.

No dataset host is reachable from everywhere didi runs, so this makes a reward-labelled
dataset that mixes distinct gaits and speeds, offline. Each behaviour is a linear policy
a = clip(W (s - mu) / sigma, -1, 1) found by augmented random search (ARS, Mania et al.
2018: antithetic perturbations, the best directions kept, steps scaled by the spread of
their returns, running state normalisation) for its own objective: the env's reward with
the forward-velocity term v replaced by the behaviour's speed term ("max": v, as the env's
own reward; "speed:C": -|v - C|, hold speed C; C < 0 runs backwards). The search runs on
short episodes; the data are full episodes of each policy with Gaussian action noise drawn
per episode (some episodes near the policy, some far from it), and the rewards recorded
are the env's own reward, whatever the behaviour's objective was.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Self

import numpy as np
import numpy.typing as npt
from pydantic import Field, model_validator

from didi_cli.config import Config
from didi_cli.data.episodes import Episodes, EvalLabels, from_episode_list

F64Array = npt.NDArray[np.float64]


class LocomotionMixConfig(Config):
    """Settings of the locomotion-mix generator."""

    env: str = Field(default="HalfCheetah-v4", description="the Gymnasium MuJoCo env")
    behaviours: dict[str, str] = Field(
        default_factory=lambda: {
            "run": "max",
            "jog": "speed:3",
            "walk": "speed:1",
            "back": "speed:-2",
        },
        description='behaviour name -> "max" (as fast as it can) or "speed:C" (C m/s)',
    )
    episodes: int = Field(default=160, gt=0, description="episodes, balanced over behaviours")
    episode_steps: int = Field(default=1000, gt=0, description="steps per episode")
    action_noise: tuple[float, float] = Field(
        default=(0.0, 0.3), description="range the per-episode action noise std is drawn from"
    )
    search_iterations: int = Field(
        default=250, ge=0, description="random-search iterations per behaviour's controller"
    )
    search_directions: int = Field(default=16, gt=0, description="search directions per iteration")
    search_top: int = Field(default=8, gt=0, description="best directions the step follows")
    search_steps: int = Field(default=300, gt=0, description="episode length while searching")
    step_size: float = Field(default=0.02, gt=0, description="search step size")
    exploration: float = Field(default=0.03, gt=0, description="search perturbation size")
    seed: int = Field(default=0, description="random seed (the same seed, the same arrays)")

    @model_validator(mode="after")
    def _check(self) -> Self:
        if not self.behaviours:
            raise ValueError("behaviours must name at least one behaviour")
        for name, spec in self.behaviours.items():
            speed_term(spec, name)  # raises on a bad spec
        if self.search_top > self.search_directions:
            raise ValueError("search_top must be at most search_directions")
        low, high = self.action_noise
        if not 0.0 <= low <= high:
            raise ValueError("action_noise must be (low, high) with 0 <= low <= high")
        return self


def speed_term(spec: str, name: str = "") -> Callable[[float], float]:
    """The behaviour's reward for forward velocity v."""
    if spec == "max":
        return lambda v: v
    if spec.startswith("speed:"):
        try:
            target = float(spec.removeprefix("speed:"))
        except ValueError:
            target = float("nan")
        if np.isfinite(target):
            return lambda v: -abs(v - target)
    raise ValueError(f"behaviour {name!r}: speed term {spec!r} is not 'max' or 'speed:C'")


@dataclass
class LinearPolicy:
    """a = clip(W (s - mu) / sigma, -1, 1), with the state statistics ARS keeps."""

    weights: F64Array
    mean: F64Array
    var: F64Array
    count: float = 0.0

    def act(self, obs: F64Array, weights: F64Array | None = None) -> F64Array:
        w = self.weights if weights is None else weights
        return np.clip(w @ ((obs - self.mean) / np.sqrt(self.var + 1e-8)), -1.0, 1.0)

    def update_stats(self, states: F64Array) -> None:
        """Merges a batch of visited states into the running mean and variance."""
        n, m = self.count, len(states)
        mean = (self.mean * n + states.sum(0)) / (n + m)
        if n == 0:
            self.var = states.var(0) + 1e-2
        else:
            spread = ((states - mean) ** 2).sum(0) + n * (self.mean - mean) ** 2
            self.var = (self.var * n + spread) / (n + m)
        self.mean, self.count = mean, n + m


def episode(
    env: Any,
    policy: LinearPolicy,
    steps: int,
    rng: np.random.Generator,
    *,
    objective: Callable[[float], float],
    weights: F64Array | None = None,
    noise: float = 0.0,
) -> tuple[F64Array, F64Array, F64Array, float, bool]:
    """One episode: (observations, actions, env rewards, objective's return, terminated)."""
    o, _ = env.reset(seed=int(rng.integers(2**31)))
    obs, acts, rewards, score, terminated = [], [], [], 0.0, False
    for _ in range(steps):
        a = policy.act(o, weights)
        if noise > 0:
            a = np.clip(a + noise * rng.standard_normal(a.shape), -1.0, 1.0)
        obs.append(o)
        acts.append(a)
        o, r, terminated, truncated, info = env.step(a)
        v = float(info["x_velocity"])
        rewards.append(float(r))
        score += float(r) - v + objective(v)
        if terminated or truncated:
            break
    return np.asarray(obs), np.asarray(acts), np.asarray(rewards), score, bool(terminated)


def search(
    env: Any,
    objective: Callable[[float], float],
    config: LocomotionMixConfig,
    rng: np.random.Generator,
    progress: Callable[[int], None] | None = None,
) -> LinearPolicy:
    """ARS (V2-t) for ``objective``: config.search_iterations updates of W."""
    obs_dim = int(np.prod(env.observation_space.shape))
    act_dim = int(np.prod(env.action_space.shape))
    policy = LinearPolicy(np.zeros((act_dim, obs_dim)), np.zeros(obs_dim), np.ones(obs_dim))
    nu, top = config.exploration, config.search_top
    for it in range(config.search_iterations):
        deltas = rng.standard_normal((config.search_directions, act_dim, obs_dim))
        visited: list[F64Array] = []
        plus: list[float] = []
        minus: list[float] = []
        for d in deltas:
            for sign, out in ((1.0, plus), (-1.0, minus)):
                o, _, _, score, _ = episode(
                    env,
                    policy,
                    config.search_steps,
                    rng,
                    objective=objective,
                    weights=policy.weights + sign * nu * d,
                )
                out.append(score)
                visited.append(o)
        rp, rm = np.asarray(plus), np.asarray(minus)
        best = np.argsort(-np.maximum(rp, rm))[:top]
        spread = float(np.concatenate([rp[best], rm[best]]).std()) + 1e-8
        step = np.einsum("i,ijk->jk", rp[best] - rm[best], deltas[best])
        policy.weights = policy.weights + config.step_size / (top * spread) * step
        policy.update_stats(np.concatenate(visited))
        if progress is not None:
            progress(it + 1)
    return policy


def generate_locomotion_mix(
    config: LocomotionMixConfig, progress: Callable[[int, int], None] | None = None
) -> tuple[Episodes, EvalLabels]:
    """Trains one policy per behaviour, then records config.episodes episodes, behaviours
    balanced and shuffled by seed. progress(done, total) counts search iterations and
    recorded episodes together."""
    from didi_cli.envs import make

    names = tuple(config.behaviours)
    seeds = np.random.SeedSequence(config.seed).spawn(len(names) + 1)
    order = np.random.default_rng(seeds[-1]).permutation(np.arange(config.episodes) % len(names))
    total = len(names) * config.search_iterations + config.episodes
    done = 0

    def tick(_: int = 0) -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(done, total)

    env = make(config.env)
    try:
        rngs = [np.random.default_rng(s) for s in seeds[:-1]]
        policies = [
            search(env, speed_term(config.behaviours[n]), config, rngs[i], tick)
            for i, n in enumerate(names)
        ]
        observations, actions, rewards, terminated, labels = [], [], [], [], []
        for mode in order.tolist():
            rng = rngs[mode]
            noise = float(rng.uniform(*config.action_noise))
            o, a, r, _, term = episode(
                env,
                policies[mode],
                config.episode_steps,
                rng,
                objective=speed_term(config.behaviours[names[mode]]),
                noise=noise,
            )
            observations.append(o)
            actions.append(a)
            rewards.append(r)
            terminated.append(term)
            labels.append(np.full(len(r), mode, dtype=np.int64))
            tick()
    finally:
        env.close()
    episodes = from_episode_list(
        observations, actions, rewards, terminated, source=f"locomotion-mix ({config.env})"
    )
    return episodes, EvalLabels(mode=np.concatenate(labels), names=names)
