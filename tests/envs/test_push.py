"""Push environments: Gymnasium contract, physics, coverage, and agreement with the
Diffusion Policy human Push-T data (skipped when shared/datasets is absent)."""

from __future__ import annotations

import math
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import numpy.typing as npt
import pytest
from gymnasium.utils.env_checker import check_env
from shapely.geometry import Point, box

from didi_cli.envs import (
    GOAL_POSE,
    PUSH_ENV_IDS,
    SHAPES,
    PushEnv,
    block_polygon,
    centre_of_mass,
    coverage,
    coverage_of_poses,
    register_envs,
    reward_from_coverage,
    shape_area,
)

HUMAN_DATA = (
    Path(__file__).resolve().parents[2].parent / "shared/datasets/pusht_cchi_v7_replay.zarr"
)

F64 = npt.NDArray[np.float64]


def _quiet_check_env(env: gym.Env[F64, F64]) -> None:
    # check_env raises on contract violations; its advice (normalise the action space)
    # does not apply to an absolute-position action.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env)


# --- Gymnasium contract ----------------------------------------------------------------
@pytest.mark.parametrize("shape", list(PUSH_ENV_IDS))
def test_check_env_direct_and_registered(shape: str) -> None:
    _quiet_check_env(PushEnv(shape, render_mode="rgb_array"))
    env = gym.make(PUSH_ENV_IDS[shape])
    assert env.spec is not None and env.spec.max_episode_steps == 300
    assert isinstance(env.unwrapped, PushEnv) and env.unwrapped.shape == shape
    _quiet_check_env(env.unwrapped)


def test_registered_env_truncates_at_300_steps() -> None:
    env = gym.make("didi/PushT-v0")
    env.reset(seed=0)
    truncated, steps = False, 0
    while not truncated:
        # Park the agent in a corner so the block never reaches the goal.
        _, _, terminated, truncated, _ = env.step(np.array([20.0, 20.0]))
        assert not terminated
        steps += 1
    assert steps == 300


def test_importing_envs_pulls_in_neither_torch_nor_h5py() -> None:
    code = (
        "import sys, didi_cli.envs, didi_cli.data.generators; "
        "print(sorted({'torch', 'h5py'} & set(sys.modules)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_registering_twice_is_silent() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        register_envs()
        register_envs()


def test_bad_arguments_are_rejected_with_the_valid_values() -> None:
    with pytest.raises(ValueError, match="'T', 'F', '7'"):
        PushEnv("L")
    with pytest.raises(ValueError, match="rgb_array"):
        PushEnv("T", render_mode="human")
    with pytest.raises(ValueError, match="x_min < x_max"):
        PushEnv("T", obstacles=[(10.0, 10.0, 5.0, 20.0)])
    with pytest.raises(ValueError, match="shape 'T' only"):
        PushEnv("F", legacy_physics=True)
    env = PushEnv("T")
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"start": [0, 0, 0, 0, 0]})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 1.0]))


def test_reset_is_deterministic_for_a_seed() -> None:
    env_a, env_b = PushEnv("F"), PushEnv("F")
    obs_a, _ = env_a.reset(seed=7)
    obs_b, _ = env_b.reset(seed=7)
    assert np.array_equal(obs_a, obs_b)
    actions = np.random.default_rng(0).uniform(0, 512, size=(30, 2))
    for action in actions:
        step_a, step_b = env_a.step(action), env_b.step(action)
        assert np.array_equal(step_a[0], step_b[0]) and step_a[1] == step_b[1]
    assert not np.array_equal(env_a.reset(seed=8)[0], obs_a)


def test_reset_distribution_matches_push_t() -> None:
    env = PushEnv("T")
    starts = np.array([env.reset(seed=s)[0] for s in range(200)])
    assert starts[:, :2].min() >= 50 and starts[:, :2].max() <= 450
    assert starts[:, 2:4].min() >= 100 and starts[:, 2:4].max() <= 400
    assert np.ptp(starts[:, 4]) > 5.0  # angles spread over the whole circle


def test_observation_and_action_layout() -> None:
    env = PushEnv("7")
    state = np.array([100.0, 120.0, 300.0, 310.0, 1.25])
    obs, info = env.reset(options={"state": state})
    assert obs.shape == (5,) and obs.dtype == np.float64
    assert np.allclose(obs, state, atol=1e-9)  # block_x/y is the body origin, not the CoG
    act_space, obs_space = env.action_space, env.observation_space
    assert isinstance(act_space, gym.spaces.Box) and isinstance(obs_space, gym.spaces.Box)
    assert act_space.shape == (2,) and act_space.dtype == np.float64
    assert np.array_equal(act_space.low, [0, 0]) and np.array_equal(act_space.high, [512, 512])
    assert obs_space.dtype == np.float64 and np.array_equal(obs_space.low, np.zeros(5))
    assert np.allclose(obs_space.high, [512, 512, 512, 512, 2 * math.pi])
    assert set(info) >= {"coverage", "is_success", "block_pose", "agent_pos", "goal_pose"}
    assert np.allclose(info["block_pose"], state[2:5]) and np.allclose(info["agent_pos"], state[:2])
    assert np.allclose(info["goal_pose"], GOAL_POSE)
    # Negative angles come back wrapped into [0, 2pi).
    obs, _ = env.reset(options={"state": [100.0, 120.0, 300.0, 310.0, -0.5]})
    assert obs[4] == pytest.approx(2 * math.pi - 0.5)


def test_observations_stay_in_the_box_under_wild_actions() -> None:
    env = PushEnv("T")
    rng = np.random.default_rng(1)
    for seed in range(3):
        env.reset(seed=seed)
        for action in rng.choice([0.0, 512.0], size=(150, 2)):
            obs, reward, *_ = env.step(action)
            assert env.observation_space.contains(obs)
            assert 0.0 <= float(reward) <= 1.0


@pytest.mark.parametrize("shape", list(SHAPES))
def test_block_mass_properties_come_from_density(shape: str) -> None:
    env = PushEnv(shape)
    env.reset(seed=0)
    assert env.block.mass == pytest.approx(1.0)
    assert tuple(env.block.center_of_gravity) == pytest.approx(centre_of_mass(shape))
    assert block_polygon(shape, (0.0, 0.0, 0.0)).area == pytest.approx(shape_area(shape))
    assert centre_of_mass("T") == pytest.approx((0.0, 285.0 / 7.0))


# --- physics ---------------------------------------------------------------------------
def test_block_is_quasi_static() -> None:
    env = PushEnv("T")
    # Agent below the stem (stem bottom at y = 370), pushing up (-y).
    env.reset(options={"state": [256.0, 400.0, 256.0, 250.0, 0.0]})
    for _ in range(5):
        obs, *_ = env.step(np.array([256.0, 330.0]))
    assert obs[3] < 240.0  # it was pushed
    hold = obs[:2].copy()
    poses = []
    for _ in range(8):
        obs, *_ = env.step(hold)  # stop: target where the agent already is
        poses.append(obs[2:5].copy())
    drift = np.abs(np.diff(poses, axis=0)).max(axis=1)
    assert drift[3:].max() < 0.5, drift  # at rest within a few steps
    # Pull away: the block does not coast.
    before = obs[2:5].copy()
    for _ in range(5):
        obs, *_ = env.step(np.array([256.0, 480.0]))
    assert np.abs(obs[2:5] - before).max() < 1e-6
    assert np.hypot(*env.block.velocity) < 1e-9


def test_obstacle_stops_the_agent_and_the_block() -> None:
    env = PushEnv("T", obstacles=[(200.0, 200.0, 240.0, 312.0)])
    env.reset(options={"state": [100.0, 256.0, 400.0, 100.0, 0.0]})
    for _ in range(20):
        obs, *_ = env.step(np.array([300.0, 256.0]))
    assert obs[0] == pytest.approx(200.0 - 15.0, abs=0.5)  # touching the obstacle's face
    for _ in range(20):  # sliding along it is allowed
        obs, *_ = env.step(np.array([300.0, 150.0]))
    assert obs[:2] == pytest.approx([300.0, 150.0], abs=1.0)
    # Pushed up, the block's top edge would reach y = 195; an obstacle ending at y = 200
    # holds it there (a deeper push would squeeze it out: the agent has infinite mass).
    top_edge = {}
    for obstacles in ([], [(150.0, 150.0, 360.0, 200.0)]):
        env.reset(options={"state": [256.0, 480.0, 256.0, 300.0, 0.0], "obstacles": obstacles})
        for _ in range(15):
            obs, *_ = env.step(np.array([256.0, 330.0]))
        top_edge[len(obstacles)] = block_polygon("T", obs[2:5]).bounds[1]
    assert top_edge[0] == pytest.approx(195.0, abs=0.5)
    assert top_edge[1] > 198.0, top_edge


def test_agent_started_inside_an_obstacle_is_pushed_out() -> None:
    env = PushEnv("T", obstacles=[(50.0, 50.0, 150.0, 100.0)])
    env.reset(options={"state": [60.0, 75.0, 300.0, 300.0, 0.0]})  # nearest face: x = 50
    obs, *_ = env.step(np.array([60.0, 75.0]))
    assert obs[0] == pytest.approx(50.0 - 15.0, abs=0.5)


def test_reset_keeps_clear_of_obstacles() -> None:
    obstacles = [(100.0, 100.0, 250.0, 250.0), (300.0, 300.0, 420.0, 420.0)]
    env = PushEnv("F", obstacles=obstacles)
    for seed in range(30):
        obs, _ = env.reset(seed=seed)
        block = block_polygon("F", obs[2:5])
        assert block.distance(Point(obs[0], obs[1])) >= 15.0
        for x0, y0, x1, y1 in obstacles:
            assert not block.intersects(box(x0, y0, x1, y1))
            nx, ny = min(max(obs[0], x0), x1), min(max(obs[1], y0), y1)
            assert math.hypot(obs[0] - nx, obs[1] - ny) >= 15.0


# --- coverage and reward ---------------------------------------------------------------
def test_goal_pose_option_changes_coverage() -> None:
    env = PushEnv("T")
    at_goal = [60.0, 60.0, *GOAL_POSE]
    _, info = env.reset(options={"state": at_goal})
    assert info["coverage"] == pytest.approx(1.0) and info["is_success"]
    _, reward, terminated, _, info = env.step(np.array([60.0, 60.0]))
    assert reward == pytest.approx(1.0) and terminated
    _, info = env.reset(options={"state": at_goal, "goal_pose": (256.0, 226.0, math.pi / 4)})
    assert 0.3 < info["coverage"] < 0.9 and not info["is_success"]
    assert np.allclose(info["goal_pose"], [256.0, 226.0, math.pi / 4])
    _, info = env.reset(options={"state": at_goal})  # the override lasted one episode
    assert info["coverage"] == pytest.approx(1.0)


@pytest.mark.parametrize("shape", list(SHAPES))
def test_coverage_helpers_agree(shape: str) -> None:
    rng = np.random.default_rng(0)
    poses = np.column_stack(
        [rng.uniform(200, 310, 50), rng.uniform(200, 310, 50), rng.uniform(0, 2 * np.pi, 50)]
    )
    batch = coverage_of_poses(shape, poses, GOAL_POSE)
    single = np.array([coverage(shape, p, GOAL_POSE) for p in poses])
    assert batch.shape == (50,) and batch.dtype == np.float64
    assert np.allclose(batch, single, atol=1e-12)
    assert batch.min() >= 0.0 and batch.max() <= 1.0 and batch.max() > 0.1
    assert coverage(shape, GOAL_POSE) == pytest.approx(1.0)
    assert coverage(shape, (50.0, 50.0, 0.0)) == 0.0
    assert reward_from_coverage(0.95 / 2) == pytest.approx(0.5)
    assert reward_from_coverage(0.99) == 1.0
    assert np.array_equal(reward_from_coverage(np.array([0.0, 0.95, 1.0])), [0.0, 1.0, 1.0])


# --- rendering -------------------------------------------------------------------------
def test_render_draws_the_scene() -> None:
    env = PushEnv("F", render_mode="rgb_array", render_size=96, obstacles=[(400, 400, 450, 450)])
    env.reset(options={"state": [80.0, 80.0, 300.0, 200.0, 0.3]})
    frame = env.render()
    assert frame is not None and frame.shape == (96, 96, 3) and frame.dtype == np.uint8
    colours = {tuple(c) for c in frame.reshape(-1, 3)}
    assert len(colours) >= 5  # border, floor, goal, block, agent, obstacle
    assert (frame[..., 2] > frame[..., 0] + 100).sum() > 20  # the blue agent is there
    env.step(np.array([400.0, 80.0]))
    moved = env.render()
    assert moved is not None and not np.array_equal(moved, frame)  # the agent moved on screen
    assert PushEnv("T").render() is None


# --- agreement with the Diffusion Policy human data ------------------------------------
@pytest.fixture(scope="module")
def human() -> dict[str, F64]:
    if not HUMAN_DATA.exists():
        pytest.skip(f"human Push-T data not found at {HUMAN_DATA} (shared/datasets absent)")
    import zarr

    root = zarr.open_group(str(HUMAN_DATA), mode="r")
    return {
        "state": np.asarray(root["data/state"], dtype=np.float64),
        "action": np.asarray(root["data/action"], dtype=np.float64),
        "ends": np.asarray(root["meta/episode_ends"], dtype=np.int64),
    }


def _raster_coverage(shape: str, block_poses: F64, goal_pose: tuple[float, float, float]) -> F64:
    """Independent coverage: one point in each 0.5-px cell of the goal's boxes, tested against
    the block's boxes in the block's own frame (no shapely). The points are jittered inside
    their cells so that block edges parallel to the grid add no bias."""
    cell = 0.5
    rng = np.random.default_rng(0)
    points = []
    for x0, y0, x1, y1 in SHAPES[shape]:
        xs = np.arange(x0, x1, cell)
        ys = np.arange(y0, y1, cell)
        corners = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
        points.append(corners + rng.uniform(0.0, cell, size=corners.shape))
    local = np.concatenate(points)
    gx, gy, ga = goal_pose
    world_x = math.cos(ga) * local[:, 0] - math.sin(ga) * local[:, 1] + gx
    world_y = math.sin(ga) * local[:, 0] + math.cos(ga) * local[:, 1] + gy
    out = np.empty(len(block_poses))
    for i, (bx, by, ba) in enumerate(block_poses):
        dx, dy = world_x - bx, world_y - by
        u = math.cos(ba) * dx + math.sin(ba) * dy  # R(-angle) (p - origin)
        v = -math.sin(ba) * dx + math.cos(ba) * dy
        inside = np.zeros(len(u), dtype=bool)
        for x0, y0, x1, y1 in SHAPES[shape]:
            inside |= (u >= x0) & (u <= x1) & (v >= y0) & (v <= y1)
        out[i] = inside.mean()
    return out


def test_human_final_coverage(human: dict[str, F64]) -> None:
    finals = human["state"][human["ends"] - 1, 2:5]
    ours = coverage_of_poses("T", finals, (256.0, 256.0, math.pi / 4))
    median = float(np.median(ours))
    print(f"median coverage of the 206 human final states: {median:.4f}")
    assert 0.80 <= median <= 0.90, median
    raster = _raster_coverage("T", finals, (256.0, 256.0, math.pi / 4))
    worst = float(np.abs(raster - ours).max())
    assert worst < 0.01, f"raster and shapely coverage differ by up to {worst:.4f}"


def _replay_errors(human: dict[str, F64], *, legacy_physics: bool) -> F64:
    """Distance between the replayed and the recorded final block position, per episode."""
    env = PushEnv("T", legacy_physics=legacy_physics)
    state, action, ends = human["state"], human["action"], human["ends"]
    starts = np.concatenate([[0], ends[:-1]])
    errors = []
    for start, end in zip(starts, ends, strict=True):
        obs, _ = env.reset(options={"state": state[start]})
        # state[t + 1] is the result of action[t]: the last action has no recorded result.
        for t in range(start, end - 1):
            obs, *_ = env.step(action[t])
        errors.append(float(np.linalg.norm(obs[2:4] - state[end - 1, 2:4])))
    return np.asarray(errors)


def test_human_replay_default_physics(human: dict[str, F64]) -> None:
    errors = _replay_errors(human, legacy_physics=False)
    median = float(np.median(errors))
    print(f"default physics: median final block error {median:.1f} px")
    # Contacts are chaotic over ~125 steps; the density-based CoG and friction 1 differ
    # from the recording's, so only closeness for most episodes is expected.
    assert median < 40.0, median
    assert np.mean(errors < 60.0) > 0.7


def test_human_replay_legacy_physics_is_exact(human: dict[str, F64]) -> None:
    errors = _replay_errors(human, legacy_physics=True)
    print(f"legacy physics: median final block error {np.median(errors):.2e} px")
    assert np.median(errors) < 0.01
    assert np.mean(errors < 0.1) > 0.95


def test_goal_radius_makes_success_positional_and_the_reward_sparse() -> None:
    env = PushEnv("T")
    start = np.array([100.0, 100.0, 256.0, 256.0, 0.0])
    near = (272.0, 256.0, 0.0)  # 16 px off
    obs, info = env.reset(options={"state": start, "goal_pose": near})
    assert not info["is_success"]  # coverage says no
    obs, info = env.reset(options={"state": start, "goal_pose": near, "goal_radius": 20.0})
    assert info["is_success"] and env.goal_distance(obs) == pytest.approx(16.0)
    far = (256.0, 356.0, 0.0)
    env.reset(options={"state": start, "goal_pose": far, "goal_radius": 20.0})
    _, reward, terminated, _, info = env.step(np.array([100.0, 100.0]))
    assert reward == 0.0 and not terminated and not info["is_success"]
    with pytest.raises(ValueError, match="goal_radius"):
        env.reset(options={"goal_radius": -1.0})
