"""Label-free mixtures of goal-directed strategies of a point mass, with no simulator.

A point of unit mass moves in ``dims`` dimensions under the commanded acceleration (the
action, clipped to ``max_accel``): v' = v + a dt, x' = x + v' dt. The observation is
[position, velocity], or that vector carried into ``state_dim`` dimensions by a random
rotation whose extra directions hold small noise. Each strategy is a velocity controller
towards its own targets; ``variant`` chooses how the strategies differ:

- ``goals``: each strategy goes to its own goal, the goals spread round a circle;
- ``paths``: one goal, each strategy reaches it via its own waypoint;
- ``cycles``: circling the origin, anticlockwise or clockwise, at radii that grow every
  second strategy;
- ``speeds``: one straight path to one goal, strategy k at speed * (k + 1) / 2.

Every episode starts from one shared distribution (a ball round the origin, small
velocities), so a start state never reveals the strategy. Per episode the speed and the
targets are jittered and the acceleration carries temporally correlated noise, so the
episodes of one strategy differ. The seed draws the starts, the noise and the layout (the
goals' and waypoints' directions, the embedding): a seed no tuning used is a fresh
variant. Rewards are zero: the data is label-free, and a strategy's reward would name it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Literal, Self

import numpy as np
import numpy.typing as npt
from pydantic import Field, model_validator

from didi_cli.config import Config
from didi_cli.data.episodes import Episodes, EvalLabels, from_episode_list

F64Array = npt.NDArray[np.float64]
Variant = Literal["goals", "paths", "cycles", "speeds"]

_VELOCITY_GAIN = 3.0  # 1/s: how fast the commanded acceleration closes the velocity error
_ARRIVAL_TIME = 0.5  # s: slow down this far (in time) before a final target, no overshoot
_RADIAL_GAIN = 2.0  # 1/s: pull back onto a cycle's circle
_NOISE_MEMORY = 0.8  # per-step correlation of the action noise: wobbles, not jitter
_GOAL_SPREAD = 0.2  # fraction of the spacing between goals a goal's direction may move


class PointMixConfig(Config):
    """Settings of the point-mix generator; lengths in units, times in seconds."""

    variant: Variant = Field(
        default="goals", description="how strategies differ: goals, paths, cycles or speeds"
    )
    episodes: int = Field(default=300, gt=0, description="episodes over all strategies")
    strategies: int = Field(default=4, ge=2, le=8, description="number of strategies")
    seed: int = Field(default=0, description="random seed: starts, noise and the layout")
    dims: int = Field(default=2, ge=1, le=3, description="dimensions the point moves in")
    state_dim: int = Field(
        default=0,
        ge=0,
        le=64,
        description="observation size after a random rotation (0: position and velocity)",
    )
    embed_noise: float = Field(
        default=0.02, ge=0.0, le=1.0, description="noise on the embedding's extra dimensions"
    )
    frequency_ratio: float = Field(
        default=1.0,
        gt=0.0,
        le=1.0,
        description="strategy k's share of episodes goes as ratio**k (1: balanced)",
    )
    steps: tuple[int, int] = Field(default=(40, 80), description="range of episode lengths")
    dt: float = Field(default=0.1, gt=0.0, le=1.0, description="time step")
    extent: float = Field(default=3.0, gt=0.0, description="size of the goals' layout")
    speed: float = Field(default=2.0, gt=0.0, description="cruise speed")
    max_accel: float = Field(default=5.0, gt=0.0, description="largest commanded acceleration")
    start_radius: float = Field(default=1.0, ge=0.0, description="radius of the start ball")
    start_speed: float = Field(default=0.2, ge=0.0, description="spread of the start velocity")
    speed_jitter: float = Field(
        default=0.1, ge=0.0, lt=0.5, description="relative spread of an episode's speed"
    )
    target_jitter: float = Field(
        default=0.15, ge=0.0, description="spread of an episode's goal and waypoint"
    )
    action_noise: float = Field(
        default=0.5, ge=0.0, description="spread of the correlated acceleration noise"
    )

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        low, high = self.steps
        if not 2 <= low <= high:
            raise ValueError("steps must be (low, high) with 2 <= low <= high")
        if self.variant != "speeds" and self.dims < 2:  # no room for goals apart on a line
            raise ValueError(f"variant {self.variant} needs dims >= 2 (speeds alone runs in 1)")
        if 0 < self.state_dim < 2 * self.dims:
            raise ValueError(f"state_dim must be 0 or at least 2 * dims = {2 * self.dims}")
        return self


def strategy_names(config: PointMixConfig) -> tuple[str, ...]:
    """The strategies' names, in label order."""
    k = range(config.strategies)
    if config.variant == "goals":
        return tuple(f"goal-{i}" for i in k)
    if config.variant == "paths":
        return tuple(f"via-{i}" for i in k)
    if config.variant == "cycles":
        return tuple(f"{'ccw' if i % 2 == 0 else 'cw'}-r{_cycle_radius(config, i):.1f}" for i in k)
    return tuple(f"speed-{_cruise_speed(config, i):.1f}" for i in k)


def strategy_counts(config: PointMixConfig) -> npt.NDArray[np.int64]:
    """Episodes per strategy: shares proportional to frequency_ratio**k, rounded so the
    counts sum to config.episodes (largest remainders first, ties to the commoner)."""
    weights = config.frequency_ratio ** np.arange(config.strategies, dtype=np.float64)
    exact = config.episodes * weights / weights.sum()
    counts = np.floor(exact).astype(np.int64)
    short = config.episodes - int(counts.sum())
    counts[np.argsort(-(exact - counts), kind="stable")[:short]] += 1
    return counts


def generate_point_mix(
    config: PointMixConfig, progress: Callable[[int, int], None] | None = None
) -> tuple[Episodes, EvalLabels]:
    """Runs config.episodes episodes, strategies in strategy_counts' shares, shuffled by seed.

    Returns flat Episodes (observations (N, state_dim or 2 * dims), actions (N, dims),
    every episode closed by a timeout) and per-transition strategy labels with names
    strategy_names(config). progress(done, total) is called after each episode.
    """
    layout_seed, mode_seed, embed_seed, *seeds = np.random.SeedSequence(config.seed).spawn(
        config.episodes + 3
    )
    layout = _layout(config, np.random.default_rng(layout_seed))
    modes = np.random.default_rng(mode_seed).permutation(
        np.repeat(np.arange(config.strategies), strategy_counts(config))
    )
    embedding = _embedding(config, np.random.default_rng(embed_seed))
    observations: list[F64Array] = []
    actions: list[F64Array] = []
    labels: list[npt.NDArray[np.int64]] = []
    for i in range(config.episodes):
        rng = np.random.default_rng(seeds[i])
        states, accels = run_episode(config, layout, int(modes[i]), rng)
        if embedding is not None:
            extra = rng.normal(0.0, config.embed_noise, (len(states), config.state_dim))
            extra[:, : states.shape[1]] = states
            states = extra @ embedding.T
        observations.append(states)
        actions.append(accels)
        labels.append(np.full(len(states), modes[i], dtype=np.int64))
        if progress is not None:
            progress(i + 1, config.episodes)
    episodes = from_episode_list(observations, actions, source=f"point-mix ({config.variant})")
    return episodes, EvalLabels(mode=np.concatenate(labels), names=strategy_names(config))


def run_episode(
    config: PointMixConfig, layout: F64Array, mode: int, rng: np.random.Generator
) -> tuple[F64Array, F64Array]:
    """One episode of strategy ``mode``: states (T, 2 * dims) [x, v] and actions (T, dims).

    layout: (strategies, 2, dims), per strategy its waypoint and final target (the goals
    variant's waypoint is its goal; cycles ignore it). The action of row t takes state t
    to state t + 1.
    """
    d, dt = config.dims, config.dt
    length = int(rng.integers(config.steps[0], config.steps[1] + 1))
    x = _in_ball(rng, d) * config.start_radius
    v = rng.normal(0.0, config.start_speed, d)
    speed = _cruise_speed(config, mode) * (1.0 + rng.uniform(-1.0, 1.0) * config.speed_jitter)
    waypoint, goal = layout[mode] + rng.normal(0.0, config.target_jitter, (2, d))
    via = config.variant == "paths"
    noise = np.zeros(d)
    noise_scale = config.action_noise * math.sqrt(1.0 - _NOISE_MEMORY**2)
    states = np.empty((length, 2 * d))
    accels = np.empty((length, d))
    for t in range(length):
        if via and np.linalg.norm(waypoint - x) < 0.2 * config.extent:
            via = False  # passed the waypoint: on to the goal
        if config.variant == "cycles":
            v_want = _circling(x, speed, _cycle_radius(config, mode), 1.0 - 2.0 * (mode % 2))
        else:
            v_want = _towards(waypoint if via else goal, x, speed, arrive=not via)
        noise = _NOISE_MEMORY * noise + noise_scale * rng.normal(0.0, 1.0, d)
        a = _VELOCITY_GAIN * (v_want - v) + noise
        a *= min(1.0, config.max_accel / max(float(np.linalg.norm(a)), 1e-12))
        states[t, :d], states[t, d:] = x, v
        accels[t] = a
        v = v + a * dt
        x = x + v * dt
    return states, accels


def _layout(config: PointMixConfig, rng: np.random.Generator) -> F64Array:
    """Per strategy (waypoint, target), (strategies, 2, dims), drawn from the seed."""
    k, d, r = config.strategies, config.dims, config.extent
    out = np.zeros((k, 2, d))
    heading = _unit_vector(rng.uniform(-math.pi, math.pi), d)
    if config.variant == "goals":
        # evenly spaced round a circle, the whole turned and each moved a little, so a
        # seed's layout is fresh yet the goals stay apart
        spacing = 2.0 * math.pi / k
        turn = rng.uniform(-math.pi, math.pi)
        for i in range(k):
            angle = turn + i * spacing + rng.uniform(-1.0, 1.0) * _GOAL_SPREAD * spacing
            out[i, :] = r * _unit_vector(angle, d)
    elif config.variant == "paths":
        # the waypoints lie across the start-goal line at its midpoint, evenly spread
        across = np.zeros(d)
        across[:2] = -heading[1], heading[0]
        for i, offset in enumerate(np.linspace(-0.6, 0.6, k) * r):
            out[i, 0] = 0.5 * r * heading + offset * across
            out[i, 1] = r * heading
    elif config.variant == "speeds":
        out[:, :] = 3.0 * r * heading  # far enough that only the fast ones arrive in time
    return out


def _embedding(config: PointMixConfig, rng: np.random.Generator) -> F64Array | None:
    """A random rotation (state_dim, state_dim), or None without an embedding."""
    if config.state_dim == 0:
        return None
    q, upper = np.linalg.qr(rng.normal(size=(config.state_dim, config.state_dim)))
    return np.asarray(q * np.sign(np.diag(upper)), dtype=np.float64)


def _cruise_speed(config: PointMixConfig, mode: int) -> float:
    return config.speed * (mode + 1) / 2 if config.variant == "speeds" else config.speed


def _cycle_radius(config: PointMixConfig, mode: int) -> float:
    return config.extent / 3.0 * (1 + mode // 2)


def _towards(target: F64Array, x: F64Array, speed: float, *, arrive: bool) -> F64Array:
    """Velocity towards target at speed; when arriving, slowing to rest on it."""
    gap = target - x
    distance = float(np.linalg.norm(gap))
    if distance < 1e-12:
        return np.zeros_like(x)
    scale = min(speed / distance, 1.0 / _ARRIVAL_TIME) if arrive else speed / distance
    return np.asarray(gap * scale, dtype=np.float64)


def _circling(x: F64Array, speed: float, radius: float, direction: float) -> F64Array:
    """Velocity round the origin in the first plane (direction +1: anticlockwise), pulled
    onto the circle of that radius; other dimensions return to 0."""
    out = -x / _ARRIVAL_TIME
    r = float(np.linalg.norm(x[:2]))
    if r < 1e-9:  # on the centre: leave along the first axis
        out[:2] = speed, 0.0
        return out
    radial = x[:2] / r
    tangent = direction * np.array([-radial[1], radial[0]])
    out[:2] = speed * tangent + _RADIAL_GAIN * (radius - r) * radial
    return out


def _unit_vector(angle: float, dims: int) -> F64Array:
    """The unit vector at angle in the first plane (in one dimension: +1 or -1, the sign
    of cos(angle))."""
    out = np.zeros(dims)
    if dims == 1:
        out[0] = 1.0 if math.cos(angle) >= 0 else -1.0
    else:
        out[:2] = math.cos(angle), math.sin(angle)
    return out


def _in_ball(rng: np.random.Generator, dims: int) -> F64Array:
    """A point drawn uniformly from the unit ball."""
    direction = rng.normal(size=dims)
    direction /= max(float(np.linalg.norm(direction)), 1e-12)
    return np.asarray(direction * rng.uniform() ** (1.0 / dims), dtype=np.float64)
