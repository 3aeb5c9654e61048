"""Franka Kitchen's datasets: D4RL's 60-number files and Minari's dictionary observations,
imported through fetch into didi/FrankaKitchen-v1's layout, and replayed in that env.

The files are written here from the env's own rollouts (three short episodes of smooth
random actions), so the true states and velocities are known.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import pytest

from conftest import Result
from didi_cli.data.episodes import Episodes, read_episodes
from didi_cli.data.fetch import fetch
from didi_cli.data.kitchen import replay_error
from didi_cli.envs import make
from didi_cli.envs.kitchen import _TASK_QPOS, KITCHEN_ID, observation_of, qpos_index, state_of
from didi_cli.errors import DataError
from didi_cli.store import Store
from helpers import write_d4rl, write_minari

pytest.importorskip("gymnasium_robotics", reason="the Kitchen extra (gymnasium-robotics) is absent")

STEPS = (30, 40, 25)  # the recorded episodes' lengths
TASKS = ("microwave", "kettle", "light switch", "slide cabinet")  # the complete dataset's
# Measured on these rollouts (velocities up to 0.92 rad/s): the robot's velocity error at
# most 0.39 rad/s, 0.061 on average (its joints' servo does not hold one velocity through a
# step); the objects' 5e-6 at the median step, but 0.69 where the arm knocks the kettle
# and 0.14 as it settles in the first step (a contact changes a velocity within a step)
ROBOT_VELOCITY_MAX, ROBOT_VELOCITY_MEAN = 0.6, 0.1  # rad/s
OBJECT_VELOCITY_MAX, OBJECT_VELOCITY_MEDIAN = 1.0, 1e-4  # the median of each step's largest
# one step from a dataset state with the estimated velocity lands within 0.018 of where it
# lands from the true one (1.0e-3 on average); from zero velocity 0.029 (2.8e-3)
ONE_STEP_ERROR = 0.05
REPLAY_ERROR = 1e-4  # radians and metres; measured at most 3e-7 (float32 rounding)
Didi = Callable[..., Result]


@dataclass(frozen=True)
class Recording:
    observations: list[np.ndarray]  # per episode (T + 1, 59), the final one included
    actions: list[np.ndarray]  # per episode (T, 9)

    def flat(self, key: str) -> np.ndarray:
        """One row per action: the final observations left out."""
        if key == "actions":
            return np.concatenate(self.actions)
        return np.concatenate([o[:-1] for o in self.observations])

    def ends(self) -> np.ndarray:
        return np.cumsum(STEPS)


@pytest.fixture(scope="module")
def recording() -> Recording:
    env = make(KITCHEN_ID)
    observations, actions = [], []
    for episode, steps in enumerate(STEPS):
        rng = np.random.default_rng(episode)
        obs, _ = env.reset(seed=episode)
        seen, done, action = [obs], [], np.zeros(9)
        for _ in range(steps):
            action = np.clip(0.9 * action + 0.15 * rng.normal(size=9), -1, 1)
            obs, *_ = env.step(action)
            seen.append(obs)
            done.append(action.astype(np.float32))
        observations.append(np.asarray(seen))
        actions.append(np.asarray(done))
    env.close()
    return Recording(observations, actions)


def _d4rl_arrays(recording: Recording) -> dict[str, np.ndarray]:
    """D4RL's kitchen layout: positions (robot 9, objects 21), then a goal block of 30."""
    qpos, _ = state_of(recording.flat("observations"))
    goal = np.tile(np.linspace(-1, 1, 30), (len(qpos), 1))
    n = len(qpos)
    timeouts = np.zeros(n, bool)
    timeouts[recording.ends() - 1] = True
    return {
        "observations": np.concatenate([qpos, goal], axis=1).astype(np.float32),
        "actions": recording.flat("actions"),
        "rewards": np.zeros(n, np.float32),
        "terminals": np.zeros(n, bool),
        "timeouts": timeouts,
    }


def _goals(obs: np.ndarray) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(achieved_goal, desired_goal) per task, as FrankaKitchen-v1's dict observation."""
    achieved, desired = {}, {}
    for task in TASKS:
        index, goal = _TASK_QPOS[task]
        achieved[task] = obs[:, [qpos_index(i) for i in index]]
        desired[task] = np.tile(np.asarray(goal), (len(obs), 1))
    return achieved, desired


def _write_minari_kitchen(root: Path, recording: Recording, backend: str) -> Path:
    """A Minari kitchen dataset: the flat writer's, its observations then made Minari's
    dict of observation, achieved_goal and desired_goal (T + 1 rows an episode)."""
    arrays = _d4rl_arrays(recording) | {"observations": recording.flat("observations")}
    if backend == "hdf5":
        write_minari(root, arrays)
        with h5py.File(root / "data" / "main_data.hdf5", "a") as f:
            for i, obs in enumerate(recording.observations):
                group = f[f"episode_{i}"]
                del group["observations"]
                achieved, desired = _goals(obs)
                group.create_dataset("observations/observation", data=obs)
                for task in TASKS:
                    group.create_dataset(f"observations/achieved_goal/{task}", data=achieved[task])
                    group.create_dataset(f"observations/desired_goal/{task}", data=desired[task])
    else:
        import pyarrow as pa

        from data.formats import write_minari_arrow

        write_minari_arrow(root, arrays, env_id=None, refs=None)
        for i, obs in enumerate(recording.observations):
            (file,) = (root / "data" / str(i)).glob("*.arrow")
            with pa.ipc.open_file(file) as reader:
                table = reader.read_all()
            achieved, desired = _goals(obs)

            def struct(parts: dict[str, np.ndarray]) -> pa.StructArray:
                return pa.StructArray.from_arrays(
                    [pa.array(list(v)) for v in parts.values()], names=list(parts)
                )

            observations = pa.StructArray.from_arrays(
                [pa.array(list(obs)), struct(achieved), struct(desired)],
                names=["observation", "achieved_goal", "desired_goal"],
            )
            table = table.set_column(
                table.schema.get_field_index("observations"), "observations", observations
            )
            with pa.ipc.new_file(file, table.schema) as writer:
                writer.write_table(table)
    spec = {"id": "FrankaKitchen-v1", "entry_point": "x:Y", "max_episode_steps": 280}
    meta = {"dataset_id": "D4RL/kitchen/complete-v2", "data_format": backend}
    (root / "data" / "metadata.json").write_text(json.dumps(meta | {"env_spec": json.dumps(spec)}))
    return root


def _fetched(
    store: Path, name: str, from_path: Path | None = None
) -> tuple[Episodes, dict[str, object]]:
    said: list[str] = []
    artifact = fetch(Store(store), name, from_path=from_path, log=said.append).artifact
    info = dict(artifact.manifest.info) | {"said": "\n".join(said)}
    return read_episodes(artifact.file("data.h5")), info


@pytest.fixture(scope="module")
def d4rl_import(
    recording: Recording, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Episodes, dict[str, object]]:
    tmp = tmp_path_factory.mktemp("d4rl-kitchen")
    path = write_d4rl(tmp / "kitchen_complete-v0.hdf5", _d4rl_arrays(recording))
    return _fetched(tmp / "store", "kitchen-complete-v0", from_path=path)


def test_d4rl_kitchen_keeps_positions_and_estimates_velocities(
    recording: Recording, d4rl_import: tuple[Episodes, dict[str, object]]
) -> None:
    episodes, info = d4rl_import
    true = recording.flat("observations")
    assert episodes.observations.shape == (sum(STEPS), 59)
    np.testing.assert_array_equal(episodes.actions, recording.flat("actions"))
    assert episodes.episode_ends.tolist() == recording.ends().tolist()
    assert info["env"] == KITCHEN_ID
    assert "goal block dropped" in str(info["said"])
    got_qpos, got_qvel = state_of(episodes.observations)
    true_qpos, true_qvel = state_of(true)
    np.testing.assert_array_equal(got_qpos, true_qpos.astype(np.float32))
    assert not got_qvel[episodes.episode_starts].any()  # at reset, as the env starts
    error = np.abs(got_qvel - true_qvel)
    robot, objects = error[:, :9], error[:, 9:]
    assert robot.max() < ROBOT_VELOCITY_MAX and robot.mean() < ROBOT_VELOCITY_MEAN
    assert objects.max() < OBJECT_VELOCITY_MAX
    assert np.median(objects.max(axis=1)) < OBJECT_VELOCITY_MEDIAN


def test_estimated_velocities_start_rollouts_near_the_true_ones(
    recording: Recording, d4rl_import: tuple[Episodes, dict[str, object]]
) -> None:
    """didi's rollouts start at dataset states: from the estimated velocity one step lands
    near where it lands from the true one, and nearer than from none."""
    episodes, _ = d4rl_import
    next_qpos = state_of(np.concatenate([o[1:] for o in recording.observations]))[0]
    env = make(KITCHEN_ID).unwrapped
    miss: dict[str, list[float]] = {"estimated": [], "zero": []}
    for t in range(1, sum(STEPS), 2):
        qpos, qvel = state_of(episodes.observations[t])
        for kind, start in (("estimated", qvel), ("zero", np.zeros_like(qvel))):
            env.reset(options={"state": observation_of(qpos, start)})
            obs, *_ = env.step(episodes.actions[t])
            miss[kind].append(float(np.abs(state_of(obs)[0] - next_qpos[t]).max()))
    env.close()
    assert max(miss["estimated"]) < ONE_STEP_ERROR, max(miss["estimated"])
    assert np.mean(miss["estimated"]) < 0.6 * np.mean(miss["zero"]), miss


def test_recorded_actions_replay_the_recorded_states(
    recording: Recording, d4rl_import: tuple[Episodes, dict[str, object]]
) -> None:
    episodes, _ = d4rl_import
    errors = replay_error(KITCHEN_ID, episodes)
    assert errors.shape == (len(STEPS),)
    assert errors.max() < REPLAY_ERROR, errors
    assert replay_error(KITCHEN_ID, episodes, max_episodes=1).shape == (1,)
    # an action sequence that is not the recorded one does not replay
    shuffled = Episodes(
        episodes.observations,
        episodes.actions[::-1].copy(),
        episodes.rewards,
        episodes.terminals,
        episodes.timeouts,
    )
    assert replay_error(KITCHEN_ID, shuffled).min() > 100 * REPLAY_ERROR


@pytest.mark.parametrize("backend", ["hdf5", "arrow"])
def test_minari_kitchen_keeps_the_observation_and_drops_the_goals(
    recording: Recording, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, backend: str
) -> None:
    if backend == "arrow":
        pytest.importorskip("pyarrow")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    _write_minari_kitchen(
        tmp_path / "minari" / "D4RL" / "kitchen" / "complete-v2", recording, backend
    )
    episodes, info = _fetched(tmp_path / "store", "D4RL/kitchen/complete-v2")
    np.testing.assert_array_equal(
        episodes.observations, recording.flat("observations").astype(np.float32)
    )
    np.testing.assert_array_equal(episodes.actions, recording.flat("actions"))
    assert episodes.episode_ends.tolist() == recording.ends().tolist()
    assert info["env"] == KITCHEN_ID
    assert "dropped achieved_goal" in str(info["said"])
    assert replay_error(KITCHEN_ID, episodes).max() < REPLAY_ERROR


def test_a_goal_that_changes_is_not_dropped(recording: Recording, tmp_path: Path) -> None:
    root = _write_minari_kitchen(tmp_path / "m", recording, "hdf5")
    with h5py.File(root / "data" / "main_data.hdf5", "a") as f:
        goal = f["episode_1/observations/desired_goal/microwave"]
        goal[...] = goal[()] + 0.1
    with pytest.raises(DataError, match="desired_goal takes 2 values") as caught:
        fetch(Store(tmp_path / "store"), "kitchen", from_path=root)
    assert "flatten each step's observation and desired_goal" in caught.value.one_line()


def test_the_cli_imports_a_d4rl_kitchen_file(
    didi: Didi, store: Path, tmp_path: Path, recording: Recording
) -> None:
    path = write_d4rl(tmp_path / "kitchen_complete-v0.hdf5", _d4rl_arrays(recording))
    result = didi("fetch-data", "kitchen-complete-v0", "--from", str(path), "--json")
    assert result.code == 0, result.stderr
    assert result.json()["metrics"]["obs_dim"] == 59
    assert "velocities estimated by backward differences" in result.stderr


def test_kitchen_data_of_another_width_is_one_line(
    didi: Didi,
    store: Path,
    tmp_path: Path,
    recording: Recording,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    arrays = _d4rl_arrays(recording)
    arrays["observations"] = arrays["observations"][:, :30]
    path = write_d4rl(tmp_path / "short.hdf5", arrays)
    result = didi("fetch-data", "kitchen-complete-v0", "--from", str(path))
    assert result.code == 3, result.stderr
    (line,) = [ln for ln in result.stderr.splitlines() if ln.startswith("error:")]
    assert "Kitchen observations have 60 numbers" in line and "this data has 30" in line
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    missing = didi("fetch-data", "D4RL/kitchen/mixed-v2")  # not in the Minari root
    assert missing.code == 3 and "run `minari download D4RL/kitchen/mixed-v2`" in missing.stderr
