"""Gym-MuJoCo locomotion: HalfCheetah, Hopper and Walker2d through Gymnasium's MuJoCo envs,
and D4RL's normalised score.

score = 100 * (R - R_random) / (R_expert - R_random), with D4RL's reference returns per
environment (the same for its medium, medium-replay and medium-expert datasets).

The envs are Gymnasium's own (``HalfCheetah-v4`` is closest to D4RL's dynamics, ``-v5``
works too) wrapped so that ``reset(options={"state": obs})`` puts the body in the state an
observation describes, as the Push envs do: rollouts start from dataset states and clips
replay recorded episodes. The observation leaves out the torso's x position, so a state
set this way starts at x = 0 (no reward depends on x, only on its velocity). didi
registers them as ``didi/HalfCheetah-v4`` etc. (``LOCOMOTION_IDS``), so ``gym.make`` and
``gym.make_vec`` build them with the state reset.
"""

from __future__ import annotations

import os
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt
from gymnasium.envs.registration import load_env_creator

from didi_cli.errors import UsageError

# (random, expert) episode returns, as D4RL's infos.REF_MIN_SCORE / REF_MAX_SCORE
D4RL_REFERENCE: dict[str, tuple[float, float]] = {
    "halfcheetah": (-280.178953, 12135.0),
    "hopper": (-20.272305, 3234.3),
    "walker2d": (1.629008, 4592.3),
}
INSTALL_HINT = 'install the MuJoCo extra: pip install "didi-cli[mujoco]"'


# didi's id -> the Gymnasium id it wraps; v2/v3 are left out: they need the old mujoco-py
LOCOMOTION_IDS: dict[str, str] = {
    f"didi/{name}-{version}": f"{name}-{version}"
    for name in ("HalfCheetah", "Hopper", "Walker2d")
    for version in ("v4", "v5")
}


def locomotion_name(env_id: str | None) -> str | None:
    """``HalfCheetah-v4`` / ``didi/Hopper-v4`` / ``halfcheetah-medium-v2`` -> its walker's
    name (``halfcheetah``, ...); None if not one."""
    if not env_id:
        return None
    key = env_id.rsplit("/", 1)[-1].lower().replace("-", "").replace("_", "")
    return next((name for name in D4RL_REFERENCE if key.startswith(name)), None)


def normalized_score(env_id: str, returns: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """D4RL normalised score(s) of episode return(s) in ``env_id``."""
    name = locomotion_name(env_id)
    if name is None:
        raise UsageError(
            f"no D4RL reference returns for {env_id}",
            hint=f"normalised scores exist for {', '.join(D4RL_REFERENCE)}",
        )
    low, high = D4RL_REFERENCE[name]
    return 100.0 * (np.asarray(returns, dtype=np.float64) - low) / (high - low)


def mujoco_available() -> bool:
    try:
        import mujoco  # noqa: F401
    except ImportError:
        return False
    return True


def _mujoco_warning(message: str) -> None:
    """MuJoCo's warnings as Python warnings (by default it prints them and appends them to
    MUJOCO_LOG.TXT in the working directory); Gymnasium's own model files trip the
    settotalmass deprecation, which no user can act on."""
    if "settotalmass" not in message:
        warnings.warn(f"MuJoCo: {message}", RuntimeWarning, stacklevel=2)


def mujoco_warnings_as_python() -> None:
    """Routes MuJoCo's warnings through ``warnings`` (needs mujoco installed)."""
    import mujoco

    mujoco.set_mju_user_warning(_mujoco_warning)


def didi_locomotion_id(env_id: str) -> str:
    """The didi id that wraps Gymnasium's ``env_id`` (``HalfCheetah-v4`` ->
    ``didi/HalfCheetah-v4``); a didi id, or one didi does not wrap, is returned as it is."""
    wrapped = f"didi/{env_id}"
    return wrapped if LOCOMOTION_IDS.get(wrapped) == env_id else env_id


def make_locomotion(env_id: str, render_mode: str | None = None, size: int = 192) -> Any:
    """The env ``env_id`` (Gymnasium's id or didi's), resettable to an observation;
    renders offscreen at ``size`` x ``size``."""
    kwargs: dict[str, Any] = {}
    if render_mode is not None:
        kwargs = {"render_mode": render_mode, "width": size, "height": size}
    didi_id = didi_locomotion_id(env_id)
    if didi_id not in LOCOMOTION_IDS:  # e.g. v2/v3: without the state reset
        known = ", ".join(LOCOMOTION_IDS.values())
        raise UsageError(f"didi has no state-resettable {env_id}", hint=f"use one of {known}")
    with warnings.catch_warnings():  # v4 is chosen on purpose: D4RL's dynamics
        warnings.filterwarnings("ignore", message=".*is out of date.*")
        return gym.make(didi_id, **kwargs)


def state_reset_env(base: str, **kwargs: Any) -> StateReset:
    """Entry point of the ``didi/`` locomotion ids: Gymnasium's env ``base`` built bare
    (``gym.make`` adds the checker, order and time-limit wrappers around the result) and
    wrapped in ``StateReset``. ``kwargs`` go to the MuJoCo env (render_mode, width, ...)."""
    # headless: EGL renders without a display (Mesa's software EGL where there is no GPU);
    # set before gymnasium's MuJoCo modules import mujoco's renderer
    os.environ.setdefault("MUJOCO_GL", "egl")
    if not mujoco_available():
        raise UsageError(
            f"{base} needs the mujoco package, which is not installed", hint=INSTALL_HINT
        )
    mujoco_warnings_as_python()
    spec = gym.spec(base)
    try:
        creator = load_env_creator(str(spec.entry_point))
        env = creator(**{**spec.kwargs, **kwargs})
    except gym.error.DependencyNotInstalled as e:
        raise UsageError(f"{base} cannot be made: {e}", hint=INSTALL_HINT) from e
    if not isinstance(env, gym.Env):  # a vector entry point: not a walker didi knows
        raise UsageError(f"{base} is not a single Gymnasium env", hint="use a MuJoCo walker's id")
    return StateReset(env)


def render_check(env: Any) -> npt.NDArray[np.uint8]:
    """One frame, or a usage error that names the GL backend that failed."""
    try:
        return np.asarray(env.render(), dtype=np.uint8)
    except Exception as e:  # the GL layers raise many kinds of error
        backend = os.environ.get("MUJOCO_GL", "")
        raise UsageError(
            f"MuJoCo cannot render offscreen with MUJOCO_GL={backend} ({type(e).__name__}: {e})",
            hint="install an offscreen GL (Mesa's EGL: libegl1, or osmesa) or set MUJOCO_GL",
        ) from e


class StateReset(gym.Wrapper[Any, Any, Any, Any], gym.utils.RecordConstructorArgs):
    """``reset(options={"state": obs})`` sets qpos/qvel from a locomotion observation.

    Declares only the offscreen render modes: didi renders headless, and ``check_env``
    tries every declared mode (``"human"`` opens a window).
    """

    def __init__(self, env: gym.Env[Any, Any]) -> None:
        # recorded so that gym.make can rebuild the env from its spec
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)
        modes = [m for m in env.metadata.get("render_modes", []) if m != "human"]
        self.metadata = {**env.metadata, "render_modes": modes}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        options = dict(options or {})
        state = options.pop("state", None)
        x = options.pop("x", 0.0)
        obs, info = self.env.reset(seed=seed, options=options or None)
        if state is None:
            return obs, info
        base: Any = self.env.unwrapped  # a MujocoEnv
        flat = np.asarray(state, dtype=np.float64)
        if flat.shape != obs.shape:
            name = base.spec.id if base.spec is not None else type(base).__name__
            raise UsageError(
                f"state has shape {flat.shape}; {name} observations are {obs.shape}",
                hint="pass an observation of this env",
            )
        nq = base.model.nq
        # x: where the torso is (a replay keeps its path)
        base.set_state(np.concatenate([[float(x)], flat[: nq - 1]]), flat[nq - 1 :])
        return base._get_obs(), info


# where the velocities start in the observation of the walkers whose observation clips
# them to +-10 (Gymnasium's default for Hopper and Walker2d)
_CLIPPED_VELOCITY_FROM: dict[str, int] = {"hopper": 5, "walker2d": 8}


def state_observation(env_id: str, state: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """The observation ``env_id`` reports after ``reset(options={"state": state})``."""
    obs = np.asarray(state, dtype=np.float64).copy()
    start = _CLIPPED_VELOCITY_FROM.get(locomotion_name(env_id) or "")
    if start is not None:
        obs[..., start:] = np.clip(obs[..., start:], -10.0, 10.0)
    return obs


# per env: (index of the torso's x velocity in the observation, seconds per env step)
_VELOCITY: dict[str, tuple[int, float]] = {
    "halfcheetah": (8, 0.05),
    "hopper": (5, 0.008),
    "walker2d": (8, 0.008),
}
TORSO_PATH = "torso (x, z) in metres every {every}th step; x integrated from its velocity"


def _velocity(env_id: str) -> tuple[int, float]:
    name = locomotion_name(env_id)
    if name is None:
        raise UsageError(f"{env_id} is not a locomotion env", hint="use a MuJoCo walker's id")
    return _VELOCITY[name]


def forward_velocity_index(env_id: str) -> int:
    """Where the torso's forward velocity sits in ``env_id``'s observation."""
    return _velocity(env_id)[0]


def torso_path(
    env_id: str, observations: npt.NDArray[np.floating], lengths: npt.NDArray[np.integer]
) -> npt.NDArray[np.float64]:
    """(N, T+1, 2): the torso's x (from its velocity, 0 at the start) and height z per step;
    after an episode ends (``lengths``) the torso stays where it was."""
    index, dt = _velocity(env_id)
    obs = np.asarray(observations, dtype=np.float64)
    steps = np.arange(obs.shape[1] - 1)
    moving = steps[None, :] < np.asarray(lengths)[:, None]
    dx = np.where(moving, obs[:, :-1, index] * dt, 0.0)
    x = np.concatenate([np.zeros((len(obs), 1)), np.cumsum(dx, axis=1)], axis=1)
    return np.stack([x, obs[:, :, 0]], axis=-1)
