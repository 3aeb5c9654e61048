"""Push-T and its F / 7 variants: a pymunk pushing task with the Gymnasium API.

Dynamics follow Push-T of Diffusion Policy (and gym-pusht) so that its human data replays
here: 512 x 512 workspace, walls at 5..506, an agent that is a kinematic circle driven to
an absolute target by PD control (100 Hz physics, 10 Hz control), and a quasi-static
block. Differences, on purpose: the block gets its mass, moment and centre of gravity from
a uniform density (the original hand-set a centre of gravity slightly off and summed the
bar's moment twice), its shapes have friction 1 (the original set friction on the body,
where pymunk ignores it, so its contacts were frictionless), and optional static obstacles
stop the agent as well as the block.

``legacy_physics=True`` (T only) restores the original's block instead: mass 1, centre of
gravity (0, 45), moment 2 * moment_for_poly(bar), friction 0. With it the recorded actions
of the Diffusion Policy human data reproduce its recorded states to float32 precision.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import numpy.typing as npt
import pymunk
from gymnasium import spaces
from shapely.geometry import Point, Polygon, box

from didi_cli.envs.render import WALL_HIGH, WALL_LOW, WORKSPACE_SIZE, render_frame
from didi_cli.envs.shapes import (
    GOAL_POSE,
    SHAPES,
    SUCCESS_COVERAGE,
    Box,
    Pose,
    block_polygon,
    check_shape,
    com_world,
    coverage_with_goal,
    reward_from_coverage,
    shape_area,
)

F64Array = npt.NDArray[np.float64]

AGENT_RADIUS = 15.0
SIM_HZ = 100
CONTROL_HZ = 10
K_P = 100.0
K_V = 20.0
FRICTION = 1.0
WALL_RADIUS = 2.0
TWO_PI = 2.0 * math.pi
_DT = 1.0 / SIM_HZ
_SUBSTEPS = SIM_HZ // CONTROL_HZ
_RESET_OPTIONS = frozenset({"obstacles", "goal_pose", "goal_radius", "state"})
_MAX_RESET_TRIES = 10_000
# The original Push-T block (see legacy_physics): centre of gravity and bar vertices.
_LEGACY_COG = (0.0, 45.0)
_LEGACY_BAR = [(-60.0, 30.0), (60.0, 30.0), (60.0, 0.0), (-60.0, 0.0)]


def _as_obstacles(obstacles: Sequence[Sequence[float]]) -> tuple[Box, ...]:
    out: list[Box] = []
    for ob in obstacles:
        values = tuple(float(v) for v in ob)
        if len(values) != 4 or not all(math.isfinite(v) for v in values):
            raise ValueError(f"an obstacle is (x_min, y_min, x_max, y_max), got {ob!r}")
        x0, y0, x1, y1 = values
        if not (x0 < x1 and y0 < y1):
            raise ValueError(f"obstacle {ob!r} needs x_min < x_max and y_min < y_max")
        out.append((x0, y0, x1, y1))
    return tuple(out)


def _as_pose(pose: Sequence[float] | npt.ArrayLike, what: str) -> Pose:
    p = np.asarray(pose, dtype=np.float64).reshape(-1)
    if p.shape != (3,) or not np.isfinite(p).all():
        raise ValueError(f"{what} must be 3 finite numbers (x, y, angle), got {pose!r}")
    return float(p[0]), float(p[1]), float(p[2])


class PushEnv(gym.Env[F64Array, F64Array]):
    """Push a block of the given shape ("T", "F" or "7") onto its goal pose.

    Observation (5,) float64: [agent_x, agent_y, block_x, block_y, block_angle in [0, 2pi)],
    where block_x/y is the body origin (centre of the top edge), not the centre of mass.
    Action (2,) float64: absolute target position of the agent in [0, 512].
    reset(options=...) accepts "obstacles" and "goal_pose" (for that episode only),
    "state" (a 5-vector to start from exactly) and "goal_radius": a downstream task's
    success, the block's centre of mass within that many pixels of the goal pose's
    (angle free), with a sparse reward (1 on success, else 0) in place of coverage.
    """

    # gymnasium.Env declares metadata as a plain (instance-typed) attribute: no ClassVar.
    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": CONTROL_HZ}  # noqa: RUF012

    def __init__(
        self,
        shape: str = "T",
        *,
        obstacles: Sequence[tuple[float, float, float, float]] = (),
        goal_pose: tuple[float, float, float] = GOAL_POSE,
        render_mode: str | None = None,
        render_size: int = 256,
        legacy_physics: bool = False,
    ) -> None:
        self.shape = check_shape(shape)
        if legacy_physics and self.shape != "T":
            raise ValueError("legacy_physics reproduces the original Push-T block: shape 'T' only")
        self.legacy_physics = bool(legacy_physics)
        self._friction = 0.0 if self.legacy_physics else FRICTION
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            valid = ", ".join(self.metadata["render_modes"])
            raise ValueError(f"unknown render_mode {render_mode!r}; valid: None, {valid}")
        if render_size <= 0:
            raise ValueError(f"render_size must be positive, got {render_size}")
        self.render_mode = render_mode
        self.render_size = int(render_size)
        self.default_obstacles = _as_obstacles(obstacles)
        self.default_goal_pose = _as_pose(goal_pose, "goal_pose")
        self._obs_low = np.zeros(5)
        self._obs_high = np.array([WORKSPACE_SIZE] * 4 + [TWO_PI])
        self.observation_space = spaces.Box(self._obs_low, self._obs_high, dtype=np.float64)
        self.action_space = spaces.Box(0.0, WORKSPACE_SIZE, shape=(2,), dtype=np.float64)
        self._block_area = shape_area(self.shape)
        # A sane scene (Push-T's own first placement) before the first reset.
        self.obstacles: tuple[Box, ...] = self.default_obstacles
        self.goal_pose: Pose = self.default_goal_pose
        self._goal = block_polygon(self.shape, self.goal_pose)
        self.goal_radius: float | None = None
        self._build_space(self.obstacles)
        self._set_state((256.0, 400.0, 256.0, 300.0, 0.0))

    # --- scene -------------------------------------------------------------------------
    def _build_space(self, obstacles: tuple[Box, ...]) -> None:
        space = pymunk.Space()
        space.gravity = (0.0, 0.0)
        # pymunk scales velocities by damping**dt every step: damping 0 wipes the block's
        # velocity before each step, so it moves only while contacts push it (quasi-static).
        space.damping = 0.0
        lo, hi = WALL_LOW, WALL_HIGH
        corners = [(lo, hi), (lo, lo), (hi, lo), (hi, hi)]
        for a, b in zip(corners, corners[1:] + corners[:1], strict=True):
            wall = pymunk.Segment(space.static_body, a, b, WALL_RADIUS)
            wall.friction = self._friction
            space.add(wall)
        for x0, y0, x1, y1 in obstacles:
            ob = pymunk.Poly(space.static_body, [(x0, y0), (x1, y0), (x1, y1), (x0, y1)])
            ob.friction = self._friction
            space.add(ob)

        agent = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        circle = pymunk.Circle(agent, AGENT_RADIUS)
        circle.friction = self._friction
        space.add(agent, circle)

        if self.legacy_physics:
            block = pymunk.Body(1.0, 2.0 * pymunk.moment_for_poly(1.0, _LEGACY_BAR))
        else:
            block = pymunk.Body()
        parts = []
        for x0, y0, x1, y1 in SHAPES[self.shape]:
            part = pymunk.Poly(block, [(x0, y0), (x1, y0), (x1, y1), (x0, y1)])
            if not self.legacy_physics:
                part.density = 1.0 / self._block_area  # total mass 1, as in Push-T
            part.friction = self._friction
            parts.append(part)
        # Mass, moment and centre of gravity accumulate only once the shapes are in a space.
        space.add(block, *parts)
        if self.legacy_physics:
            block.center_of_gravity = _LEGACY_COG

        self.space, self.agent, self.block = space, agent, block
        self.obstacles = obstacles

    def _set_state(self, state: Sequence[float] | npt.ArrayLike) -> None:
        s = np.asarray(state, dtype=np.float64).reshape(-1)
        if s.shape != (5,) or not np.isfinite(s).all():
            raise ValueError(f"state must be 5 finite numbers, got {state!r}")
        self.agent.position = (float(s[0]), float(s[1]))
        self.agent.velocity = (0.0, 0.0)
        # Setting the angle rotates the body about its centre of gravity, which would move
        # the origin: set the angle first, then put the origin where it belongs.
        self.block.angle = float(s[4])
        self.block.position = (float(s[2]), float(s[3]))
        self.block.velocity = (0.0, 0.0)
        self.block.angular_velocity = 0.0

    def _sample_state(self, obstacles: tuple[Box, ...]) -> F64Array:
        rng = self.np_random
        walls = [box(*ob) for ob in obstacles]
        for _ in range(_MAX_RESET_TRIES):
            agent = rng.uniform(50.0, 450.0, size=2)
            block_xy = rng.uniform(100.0, 400.0, size=2)
            angle = rng.uniform(-math.pi, math.pi)
            state = np.array([agent[0], agent[1], block_xy[0], block_xy[1], angle])
            block_geom = block_polygon(self.shape, state[2:5])
            agent_geom = Point(agent[0], agent[1]).buffer(AGENT_RADIUS)
            if agent_geom.intersects(block_geom):
                continue
            if any(w.intersects(block_geom) or w.intersects(agent_geom) for w in walls):
                continue
            return state
        raise RuntimeError(
            f"no start state clear of the obstacles {obstacles} after {_MAX_RESET_TRIES} tries"
        )

    # --- gymnasium API -----------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: Mapping[str, Any] | None = None
    ) -> tuple[F64Array, dict[str, Any]]:
        super().reset(seed=seed)
        opts = dict(options or {})
        unknown = set(opts) - _RESET_OPTIONS
        if unknown:
            valid = ", ".join(sorted(_RESET_OPTIONS))
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; valid: {valid}")
        obstacles = (
            _as_obstacles(opts["obstacles"]) if "obstacles" in opts else self.default_obstacles
        )
        self.goal_pose = (
            _as_pose(opts["goal_pose"], "goal_pose")
            if "goal_pose" in opts
            else self.default_goal_pose
        )
        self._goal = block_polygon(self.shape, self.goal_pose)
        radius = opts.get("goal_radius")
        if radius is not None and not (math.isfinite(float(radius)) and float(radius) > 0):
            raise ValueError(f"goal_radius must be a positive number of pixels, got {radius!r}")
        self.goal_radius = None if radius is None else float(radius)
        self._build_space(obstacles)
        state = opts.get("state")
        self._set_state(self._sample_state(obstacles) if state is None else state)
        obs = self._observation()
        return obs, self._info(obs, self._coverage(obs))

    def step(
        self, action: F64Array | Sequence[float]
    ) -> tuple[F64Array, SupportsFloat, bool, bool, dict[str, Any]]:
        target = np.asarray(action, dtype=np.float64).reshape(-1)
        if target.shape != (2,) or not np.isfinite(target).all():
            raise ValueError(f"action must be 2 finite numbers (target x, y), got {action!r}")
        # Targets outside the action space are clipped to it, not rejected.
        tx = min(max(float(target[0]), 0.0), WORKSPACE_SIZE)
        ty = min(max(float(target[1]), 0.0), WORKSPACE_SIZE)
        agent, space, obstacles = self.agent, self.space, self.obstacles
        for _ in range(_SUBSTEPS):
            px, py = agent.position
            vx, vy = agent.velocity
            vx += (K_P * (tx - px) - K_V * vx) * _DT
            vy += (K_P * (ty - py) - K_V * vy) * _DT
            if obstacles:
                qx, qy, vx, vy = _stop_at_obstacles(px, py, vx, vy, obstacles)
                if (qx, qy) != (px, py):
                    agent.position = (qx, qy)
            agent.velocity = (vx, vy)
            space.step(_DT)
        obs = self._observation()
        cov = self._coverage(obs)
        info = self._info(obs, cov)
        reward = float(info["is_success"]) if self.goal_radius else reward_from_coverage(cov)
        return obs, reward, bool(info["is_success"]), False, info

    def render(self) -> npt.NDArray[np.uint8] | None:
        if self.render_mode is None:
            return None
        obs = self._observation()
        return render_frame(
            self.shape,
            block_pose=obs[2:5],
            goal_pose=self.goal_pose,
            agent_pos=obs[0:2],
            agent_radius=AGENT_RADIUS,
            obstacles=self.obstacles,
            size=self.render_size,
        )

    # --- helpers -----------------------------------------------------------------------
    def _observation(self) -> F64Array:
        ax, ay = self.agent.position
        bx, by = self.block.position
        obs = np.array([ax, ay, bx, by, self.block.angle % TWO_PI], dtype=np.float64)
        # A hard push can squeeze the block past a wall; keep observations in the box.
        return np.clip(obs, self._obs_low, self._obs_high)

    def _coverage(self, obs: F64Array) -> float:
        return coverage_with_goal(self.shape, obs[2:5], self._goal)

    def _info(self, obs: F64Array, cov: float) -> dict[str, Any]:
        if self.goal_radius is None:
            success = cov > SUCCESS_COVERAGE
        else:
            success = self.goal_distance(obs) <= self.goal_radius
        return {
            "coverage": cov,
            "is_success": success,
            "block_pose": obs[2:5].copy(),
            "agent_pos": obs[0:2].copy(),
            "goal_pose": np.array(self.goal_pose, dtype=np.float64),
        }

    def goal_distance(self, obs: F64Array) -> float:
        """Pixels between the block's centre of mass and the goal pose's."""
        here, goal = com_world(self.shape, obs[2:5]), com_world(self.shape, self.goal_pose)
        return float(np.linalg.norm(here - goal))

    @property
    def goal_polygon(self) -> Polygon:
        return self._goal


def state_observation(state: npt.ArrayLike) -> F64Array:
    """The observation a Push env reports after ``reset(options={"state": state})``: the
    state clipped to the workspace, its angle wrapped into [0, 2pi)."""
    s = np.asarray(state, dtype=np.float64).reshape(-1)
    obs = np.concatenate([s[:4], s[4:] % TWO_PI])
    return np.clip(obs, 0.0, np.array([WORKSPACE_SIZE] * 4 + [TWO_PI])[: len(obs)])


def _stop_at_obstacles(
    px: float, py: float, vx: float, vy: float, obstacles: tuple[Box, ...]
) -> tuple[float, float, float, float]:
    """Position and velocity that keep the agent's circle out of the static boxes.

    pymunk never collides a kinematic body with static shapes, so the agent would pass
    through obstacles. An agent already inside one (a reset state) is moved out and loses
    its velocity into the box; then the velocity is chosen so that this substep ends on
    the box surface, which drops the motion into the box and keeps the sliding part.
    """
    for ob in obstacles:
        qx, qy = _push_out(px, py, ob)
        if (qx, qy) != (px, py):
            nx, ny = qx - px, qy - py
            norm = math.hypot(nx, ny)
            into = (vx * nx + vy * ny) / norm
            if into < 0.0:
                vx, vy = vx - into * nx / norm, vy - into * ny / norm
            px, py = qx, qy
    ex, ey = px + vx * _DT, py + vy * _DT
    for ob in obstacles:
        ex, ey = _push_out(ex, ey, ob)
    return px, py, (ex - px) / _DT, (ey - py) / _DT


def _push_out(x: float, y: float, ob: Box) -> tuple[float, float]:
    """The nearest centre for the agent's circle that does not overlap box ob."""
    x0, y0, x1, y1 = ob
    r = AGENT_RADIUS
    if x <= x0 - r or x >= x1 + r or y <= y0 - r or y >= y1 + r:
        return x, y
    cx, cy = min(max(x, x0), x1), min(max(y, y0), y1)
    dx, dy = x - cx, y - cy
    dist = math.hypot(dx, dy)
    if dist >= r:
        return x, y
    if dist > 0.0:
        return cx + dx / dist * r, cy + dy / dist * r
    # Centre inside the box: leave through the nearest face.
    gaps = (x - x0, x1 - x, y - y0, y1 - y)
    side = gaps.index(min(gaps))
    if side == 0:
        return x0 - r, y
    if side == 1:
        return x1 + r, y
    if side == 2:
        return x, y0 - r
    return x, y1 + r
