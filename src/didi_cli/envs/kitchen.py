"""Franka Kitchen: Gymnasium Robotics' ``FrankaKitchen-v1`` (MuJoCo) as a flat,
state-resettable env, registered as ``didi/FrankaKitchen-v1``.

A 9-DoF Franka arm (7 arm joints, 2 fingers) in a kitchen with seven things to do
(``TASKS``). The action is the 9 joints' velocities in [-1, 1] (2 rad/s at 1), 12.5
steps a second, 280 steps an episode, as Gymnasium Robotics defines it.

The observation is Gymnasium Robotics' ``observation`` entry, 59 numbers (``LAYOUT``):
robot joint positions (9) and velocities (9), object positions (21) and velocities (20;
the kettle's free joint has 7 positions and 6 velocities). The goal entries
(``achieved_goal``, ``desired_goal``) are left out: the seven tasks' goals are fixed, so
whether a task is done is a function of the state alone (``completions``, the env's own
check: the task's joints within 0.3 of their goal). Observation noise is off by default
(Gymnasium Robotics adds some): with it the observation is not the state, and a rollout
could not start exactly where a dataset state says.

``reset(options={"state": obs})`` puts the arm and every object where ``obs`` says, as
didi's other envs do; a reset without a state starts from FrankaKitchen-v1's one start
with the arm's joints jittered by up to ``RESET_NOISE`` rad, drawn from the seed.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import os
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt

from didi_cli.errors import UsageError

KITCHEN_ID = "didi/FrankaKitchen-v1"
KITCHEN_INSTALL_HINT = 'install the Kitchen extra: pip install "didi-cli[kitchen]"'
EPISODE_STEPS = 280  # FrankaKitchen-v1's own limit
STEP_SECONDS = 0.08  # 40 physics steps of 2 ms

# the seven tasks, in the order didi numbers them (a task's index is its mode label)
TASKS: tuple[str, ...] = (
    "microwave",
    "kettle",
    "light switch",
    "slide cabinet",
    "hinge cabinet",
    "bottom burner",
    "top burner",
)

# where each part of the 59-number observation lies
LAYOUT: dict[str, slice] = {
    "robot_qpos": slice(0, 9),
    "robot_qvel": slice(9, 18),
    "object_qpos": slice(18, 39),
    "object_qvel": slice(39, 59),
}
OBS_DIM = 59
NQ, NV = 30, 29  # the model's positions and velocities: robot first, then the objects

# per task: the model's qpos entries that decide it and their goal (Gymnasium Robotics'
# OBS_ELEMENT_INDICES and OBS_ELEMENT_GOALS, the same as D4RL's), and its threshold
_TASK_QPOS: dict[str, tuple[list[int], list[float]]] = {
    "bottom burner": ([11, 12], [-0.88, -0.01]),
    "top burner": ([15, 16], [-0.92, -0.01]),
    "light switch": ([17, 18], [-0.69, -0.05]),
    "slide cabinet": ([19], [0.37]),
    "hinge cabinet": ([20, 21], [0.0, 1.45]),
    "microwave": ([22], [-0.75]),
    "kettle": ([23, 24, 25, 26, 27, 28, 29], [-0.23, 0.75, 1.62, 0.99, 0.0, 0.0, -0.06]),
}
COMPLETION_DISTANCE = 0.3
# FrankaKitchen-v1 always starts from one state; a seeded jitter of the arm's joints makes
# the seeds of a closed-loop evaluation different episodes, as Gymnasium's MuJoCo envs'
# reset noise does
RESET_NOISE = 0.01


def kitchen_available() -> bool:
    """Whether Gymnasium Robotics (and so MuJoCo) is installed; found, not imported (its
    import prints notices)."""
    return all(
        importlib.util.find_spec(name) is not None for name in ("gymnasium_robotics", "mujoco")
    )


def is_kitchen(env_id: str | None) -> bool:
    return env_id in (KITCHEN_ID, "FrankaKitchen-v1")


def qpos_index(i: int) -> int:
    """Where the model's qpos entry ``i`` lies in the observation."""
    return i if i < 9 else LAYOUT["object_qpos"].start + i - 9


def state_of(obs: npt.ArrayLike) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(qpos (..., 30), qvel (..., 29)) of observation(s) (..., 59)."""
    o = np.asarray(obs, dtype=np.float64)
    qpos = np.concatenate([o[..., LAYOUT["robot_qpos"]], o[..., LAYOUT["object_qpos"]]], -1)
    qvel = np.concatenate([o[..., LAYOUT["robot_qvel"]], o[..., LAYOUT["object_qvel"]]], -1)
    return qpos, qvel


def observation_of(qpos: npt.ArrayLike, qvel: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """The observation(s) (..., 59) of model state(s) qpos (..., 30) and qvel (..., 29)."""
    p, v = np.asarray(qpos, dtype=np.float64), np.asarray(qvel, dtype=np.float64)
    return np.concatenate([p[..., :9], v[..., :9], p[..., 9:], v[..., 9:]], axis=-1)


def completions(obs: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """(..., 7): whether each task of ``TASKS`` is done in observation(s) (..., 59)."""
    o = np.asarray(obs, dtype=np.float64)
    if o.shape[-1] != OBS_DIM:
        raise UsageError(
            f"Kitchen observations have {OBS_DIM} numbers, not {o.shape[-1]}",
            hint="pass observations of didi/FrankaKitchen-v1",
        )
    done = []
    for task in TASKS:
        index, goal = _TASK_QPOS[task]
        part = o[..., [qpos_index(i) for i in index]]
        done.append(np.linalg.norm(part - np.asarray(goal), axis=-1) < COMPLETION_DISTANCE)
    return np.stack(done, axis=-1)


def first_completions(obs: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """(7,): the step at which each task first becomes done along an episode's
    observations (T, 59), or -1 where it never does (or was done from the start)."""
    done = completions(obs)
    first = np.full(len(TASKS), -1, dtype=np.int64)
    for k in range(len(TASKS)):
        if done[0, k]:
            continue
        hits = np.flatnonzero(done[:, k])
        if len(hits):
            first[k] = int(hits[0])
    return first


def make_kitchen_env(
    tasks: list[str] | None = None,
    noise: bool = False,
    reset_noise: float = RESET_NOISE,
    render_mode: str | None = None,
    width: int = 192,
    height: int = 192,
) -> KitchenStateReset:
    """Entry point of ``didi/FrankaKitchen-v1``: Gymnasium Robotics' KitchenEnv built bare
    (``gym.make`` adds its checker and time limit around the result), flattened and made
    state-resettable. ``tasks``: those an episode is to complete (default all seven);
    ``noise``: keep Gymnasium Robotics' observation noise; ``reset_noise``: the uniform
    jitter (rad) of the arm's seven joints at a reset without a state."""
    os.environ.setdefault("MUJOCO_GL", "egl")  # headless, before mujoco's renderer loads
    if not kitchen_available():
        raise UsageError(
            f"{KITCHEN_ID} needs gymnasium-robotics, which is not installed",
            hint=KITCHEN_INSTALL_HINT,
        )
    from didi_cli.envs.locomotion import mujoco_warnings_as_python

    mujoco_warnings_as_python()
    # its import prints a notice about other envs (Adroit) to stderr
    with warnings.catch_warnings(), contextlib.redirect_stderr(io.StringIO()):
        warnings.simplefilter("ignore")
        from gymnasium_robotics.envs.franka_kitchen.kitchen_env import KitchenEnv
    unknown = sorted(set(tasks or ()) - set(TASKS))
    if unknown:
        raise UsageError(f"unknown Kitchen task(s) {unknown}", hint=f"tasks are {list(TASKS)}")
    kwargs: dict[str, Any] = {}
    if render_mode is not None:
        kwargs = {"render_mode": render_mode, "width": width, "height": height}
    if not noise:
        kwargs |= {"robot_noise_ratio": 0.0, "object_noise_ratio": 0.0}
    try:
        env = KitchenEnv(tasks_to_complete=list(tasks or TASKS), **kwargs)
    except AssertionError as e:  # its joint-type checks fail on mujoco >= 3.12
        import mujoco

        raise UsageError(
            f"Gymnasium Robotics' Kitchen does not work with mujoco {mujoco.__version__} ({e!r})",
            hint=f"use mujoco>=3.10,<3.12: {KITCHEN_INSTALL_HINT.split(': ')[1]}",
        ) from e
    if render_mode is not None:
        # Mesa's software renderer (headless, no GPU) takes 10x as long per frame with
        # shadows and reflections: 0.71 s against 0.07 s for a 192-px frame here
        env.model.light_castshadow[:] = 0
        env.model.mat_reflectance[:] = 0.0
    return KitchenStateReset(env, reset_noise)


class KitchenStateReset(gym.Env[npt.NDArray[np.float64], npt.NDArray[np.float64]]):
    """KitchenEnv with a flat observation and ``reset(options={"state": obs})``.

    ``info`` is KitchenEnv's (``step_task_completions``, ``episode_task_completions``,
    ``tasks_to_complete``) plus ``is_success``: every task of the episode done.
    Declares only the offscreen render modes: didi renders headless.
    """

    def __init__(self, env: Any, reset_noise: float = 0.0) -> None:
        self.kitchen = env
        self.reset_noise = float(reset_noise)
        self.action_space = env.action_space
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float64)
        modes = [m for m in env.metadata.get("render_modes", []) if m != "human"]
        self.metadata = {**env.metadata, "render_modes": modes}
        self.render_mode = env.render_mode

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[npt.NDArray[np.float64], dict[str, Any]]:
        super().reset(seed=seed)
        options = dict(options or {})
        state = options.pop("state", None)
        if options:
            raise UsageError(
                f"{KITCHEN_ID} takes no reset option {sorted(options)}",
                hint='its only reset option is "state"',
            )
        obs, info = self.kitchen.reset(seed=seed)
        if state is None and not self.reset_noise:
            return np.asarray(obs["observation"], dtype=np.float64), info
        if state is None:  # the arm's joints jittered around the fixed start, by the seed
            flat = np.asarray(obs["observation"], dtype=np.float64).copy()
            flat[:7] += self.np_random.uniform(-self.reset_noise, self.reset_noise, 7)
        else:
            flat = np.asarray(state, dtype=np.float64)
        if flat.shape != (OBS_DIM,):
            raise UsageError(
                f"state has shape {flat.shape}; {KITCHEN_ID} observations are ({OBS_DIM},)",
                hint="pass an observation of this env",
            )
        robot = self.kitchen.robot_env
        robot.set_state(*state_of(flat))
        # the next action's position target is read from the last observed joints
        robot_obs = robot._get_obs()
        return np.asarray(self.kitchen._get_obs(robot_obs)["observation"], np.float64), info

    def step(
        self, action: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.float64], float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.kitchen.step(action)
        info = dict(info)
        info["is_success"] = len(info["episode_task_completions"]) == len(self.kitchen.goal)
        flat = np.asarray(obs["observation"], dtype=np.float64)
        return flat, float(reward), bool(terminated), bool(truncated), info

    def render(self) -> Any:
        return self.kitchen.render()

    def close(self) -> None:
        self.kitchen.close()
