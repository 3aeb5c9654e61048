"""Label-free Push data that mixes several scripted pushing strategies.

Every episode starts from one shared distribution (block centred near the middle of the
workspace at a random angle, agent at a random bearing just outside the circle it walks
round), so each strategy is possible from each start state and a start state alone never
reveals the strategy. Starting close and walking fast makes the strategies part within
the first 20-30 steps; an agent started anywhere in the workspace can spend 60 steps
walking before its strategy shows, longer than a training segment. The strategies
push the block a fixed way across the workspace (left, right, up, down; "up" is -y, the
top of a rendered frame): the agent walks round a safe circle about the block's centre
of mass to the far side, then pushes through the centre of mass, steering back onto the
intended line. Speeds, push distance, the circle's radius, the push direction and action
noise are drawn per episode, so each strategy is a distribution of trajectories.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, Self

import numpy as np
import numpy.typing as npt
from pydantic import Field, model_validator

from didi_cli.config import Config
from didi_cli.data.episodes import Episodes, EvalLabels, from_episode_list
from didi_cli.envs.push import AGENT_RADIUS, PushEnv
from didi_cli.envs.render import WORKSPACE_SIZE
from didi_cli.envs.shapes import centre_of_mass, shape_outline

F64Array = npt.NDArray[np.float64]

# Strategy name -> direction the block is pushed (workspace coordinates, y down).
STRATEGIES: tuple[tuple[str, tuple[float, float]], ...] = (
    ("push-left", (-1.0, 0.0)),
    ("push-right", (1.0, 0.0)),
    ("push-up", (0.0, -1.0)),
    ("push-down", (0.0, 1.0)),
)
STRATEGY_NAMES: tuple[str, ...] = tuple(name for name, _ in STRATEGIES)

_CENTRE = WORKSPACE_SIZE / 2
_SAFE_MARGIN = 12.0  # gap kept between the agent's circle and the block while walking round
_LINE_GAIN = 0.01  # heading correction per pixel of drift off the intended line
_LATERAL_GAIN = 0.35  # fraction of the pusher's offset from the centre-of-mass line removed


Range = tuple[float, float]


class PushMixConfig(Config):
    """Settings of the push-mix generator; distances in workspace pixels, speeds per step."""

    shape: Literal["T", "F", "7"] = Field(default="T", description="the block: T, F or 7")
    episodes: int = Field(default=800, gt=0, description="episodes, balanced over strategies")
    seed: int = Field(default=0, description="random seed (the same seed, the same arrays)")
    start_jitter: float = Field(
        default=25.0, ge=0.0, le=60.0, description="spread of the block's start position"
    )
    start_gap: Range = Field(
        default=(0.0, 40.0), description="range of the agent's start distance from the block"
    )
    push_distance: Range = Field(
        default=(110.0, 150.0), description="range of how far the block is pushed"
    )
    push_speed: Range = Field(default=(2.0, 3.5), description="range of the pushing speed")
    transit_speed: Range = Field(
        default=(10.0, 14.0), description="range of the speed walking round the block"
    )
    safe_radius_extra: Range = Field(
        default=(0.0, 10.0), description="range of the extra clearance walking round the block"
    )
    direction_jitter_deg: float = Field(
        default=8.0, ge=0.0, le=30.0, description="spread of the push direction in degrees"
    )
    action_noise: float = Field(
        default=1.0, ge=0.0, le=10.0, description="Gaussian noise on every action"
    )
    max_steps: int = Field(default=250, gt=10, description="longest episode")

    @model_validator(mode="after")
    def _ranges_ordered(self) -> Self:
        for name in (
            "start_gap",
            "push_distance",
            "push_speed",
            "transit_speed",
            "safe_radius_extra",
        ):
            low, high = getattr(self, name)
            if not 0.0 <= low <= high:
                raise ValueError(f"{name} must be (low, high) with 0 <= low <= high")
        if self.push_distance[1] > 160.0:
            raise ValueError("push_distance above 160 pushes the block into the walls")
        return self


@dataclass(frozen=True)
class EpisodeRecord:
    """One scripted episode. observations (T, 5), actions (T, 2), rewards (T,) float64;
    push_start: first step of the push phase (the block stays put before it)."""

    observations: F64Array
    actions: F64Array
    rewards: F64Array
    push_start: int


def generate_push_mix(
    config: PushMixConfig, progress: Callable[[int, int], None] | None = None
) -> tuple[Episodes, EvalLabels]:
    """Runs config.episodes scripted episodes, strategies balanced and shuffled by seed.

    Returns flat Episodes (every episode closed by a timeout) and per-transition strategy
    labels with names STRATEGY_NAMES. progress(done, total) is called after each episode.
    """
    seeds = np.random.SeedSequence(config.seed).spawn(config.episodes + 1)
    n_modes = len(STRATEGIES)
    modes = np.random.default_rng(seeds[0]).permutation(np.arange(config.episodes) % n_modes)
    env = PushEnv(config.shape)
    observations: list[F64Array] = []
    actions: list[F64Array] = []
    rewards: list[F64Array] = []
    labels: list[npt.NDArray[np.int64]] = []
    for i in range(config.episodes):
        rng = np.random.default_rng(seeds[i + 1])
        start = sample_start(config.shape, rng, config.start_jitter, config.start_gap)
        record = run_episode(env, int(modes[i]), start, rng, config)
        observations.append(record.observations)
        actions.append(record.actions)
        rewards.append(record.rewards)
        labels.append(np.full(len(record.rewards), modes[i], dtype=np.int64))
        if progress is not None:
            progress(i + 1, config.episodes)
    episodes = from_episode_list(
        observations, actions, rewards, source=f"push-mix ({config.shape})"
    )
    return episodes, EvalLabels(mode=np.concatenate(labels), names=STRATEGY_NAMES)


def sample_start(
    shape: str, rng: np.random.Generator, jitter: float, gap: Range = (0.0, 40.0)
) -> F64Array:
    """A start state shared by all strategies: (5,) [agent_x, agent_y, block_x, block_y, angle].

    The block's centre of mass lies within jitter of the workspace centre; the agent sits
    at a uniform bearing, gap pixels outside the smallest circle it walks round.
    """
    angle = float(rng.uniform(-math.pi, math.pi))
    com = _CENTRE + rng.uniform(-jitter, jitter, size=2)
    origin = com - _rotate(np.asarray(centre_of_mass(shape)), angle)
    bearing = float(rng.uniform(-math.pi, math.pi))
    distance = _reach(shape) + AGENT_RADIUS + _SAFE_MARGIN + rng.uniform(*gap)
    agent = com + distance * np.array([math.cos(bearing), math.sin(bearing)])
    return np.array([agent[0], agent[1], origin[0], origin[1], angle])


def _reach(shape: str) -> float:
    """Distance from the shape's centre of mass to its farthest vertex."""
    return float(np.max(np.linalg.norm(shape_outline(shape) - centre_of_mass(shape), axis=1)))


def run_episode(
    env: PushEnv,
    mode: int,
    start: F64Array,
    rng: np.random.Generator,
    config: PushMixConfig,
    *,
    aim: tuple[F64Array, float] | None = None,
    turn: float | None = None,
    options: dict[str, Any] | None = None,
) -> EpisodeRecord:
    """Scripts one episode of strategy `mode` from `start` in env (reset here).

    For a downstream task's expert: ``aim`` = (push direction, distance) replaces the
    strategy's, ``turn`` (+1 or -1) fixes which way round the block it walks, and
    ``options`` go to reset (obstacles, goal); the episode then ends at success.
    """
    shape = env.shape
    base = np.asarray(STRATEGIES[mode][1])
    tilt = math.radians(rng.uniform(-config.direction_jitter_deg, config.direction_jitter_deg))
    u = _rotate(base, tilt) if aim is None else _unit(np.asarray(aim[0], dtype=np.float64))
    n = np.array([-u[1], u[0]])
    push_distance = rng.uniform(*config.push_distance) if aim is None else aim[1]
    push_speed = rng.uniform(*config.push_speed)
    transit_speed = rng.uniform(*config.transit_speed)
    safe_radius = (
        _reach(shape) + AGENT_RADIUS + _SAFE_MARGIN + rng.uniform(*config.safe_radius_extra)
    )
    com_local = np.asarray(centre_of_mass(shape))

    obs, _ = env.reset(options={**(options or {}), "state": start})
    com_start = _com(obs, com_local)
    carrot = obs[0:2].copy()  # the commanded point; the agent trails it by about a step
    pushing = False
    push_start = config.max_steps
    obs_rows: list[F64Array] = []
    act_rows: list[F64Array] = []
    rew_rows: list[float] = []
    for t in range(config.max_steps):
        com = _com(obs, com_local)
        if not pushing:
            carrot, arrived = _walk_round(carrot, com, -u, safe_radius, transit_speed, turn)
            if arrived:
                pushing, push_start = True, t
        if pushing:
            drift = float((com - com_start) @ n)
            heading = _unit(u - _LINE_GAIN * drift * n)
            side = np.array([-heading[1], heading[0]])
            offset = float((carrot - com) @ side)
            carrot = carrot + push_speed * heading - _LATERAL_GAIN * offset * side
        action = np.clip(carrot + rng.normal(0.0, config.action_noise, 2), 0.0, WORKSPACE_SIZE)
        obs_rows.append(obs)
        act_rows.append(action)
        obs, reward, terminated, _, _ = env.step(action)
        rew_rows.append(float(reward))
        if options is not None and terminated:
            break
        if pushing and float((_com(obs, com_local) - com_start) @ u) >= push_distance:
            break
    return EpisodeRecord(
        observations=np.asarray(obs_rows),
        actions=np.asarray(act_rows),
        rewards=np.asarray(rew_rows),
        push_start=push_start,
    )


def _walk_round(
    carrot: F64Array,
    centre: F64Array,
    side: F64Array,
    radius: float,
    speed: float,
    prefer: float | None = None,
) -> tuple[F64Array, bool]:
    """One step towards centre + radius * side without entering the circle (centre, radius),
    the shorter way round unless ``prefer`` (+1 or -1) says which.

    Returns the new carrot and whether it has reached that pushing position.
    """
    goal = centre + radius * side
    rel = carrot - centre
    dist = float(np.linalg.norm(rel))
    if float(np.linalg.norm(goal - carrot)) <= speed:
        return goal, True
    if dist < radius - 1e-6:  # inside the safe circle: leave it radially first
        return centre + rel / max(dist, 1e-9) * min(dist + speed, radius), False
    if not _segment_hits_disk(carrot, goal, centre, radius - 1e-6):
        return carrot + speed * _unit(goal - carrot), False
    here = math.atan2(rel[1], rel[0])
    delta = _wrap(math.atan2(side[1], side[0]) - here)
    turn = (1.0 if delta > 0 else -1.0) if prefer is None else prefer
    if turn * delta < 0:  # the long way round
        delta += turn * 2 * math.pi
    if dist > radius + speed:  # head for the tangent point on the side we turn towards
        tangent = here + turn * math.acos(radius / dist)
        target = centre + radius * np.array([math.cos(tangent), math.sin(tangent)])
        return carrot + speed * _unit(target - carrot), False
    angle = here + turn * min(speed / radius, abs(delta))
    return centre + radius * np.array([math.cos(angle), math.sin(angle)]), False


def _com(obs: F64Array, com_local: F64Array) -> F64Array:
    return np.asarray(obs[2:4] + _rotate(com_local, float(obs[4])), dtype=np.float64)


def _rotate(v: F64Array, angle: float) -> F64Array:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def _unit(v: F64Array) -> F64Array:
    norm = float(np.linalg.norm(v))
    return v / norm if norm > 0 else v


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def _segment_hits_disk(a: F64Array, b: F64Array, centre: F64Array, radius: float) -> bool:
    ab = b - a
    t = float(np.clip((centre - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(a + t * ab - centre)) < radius
