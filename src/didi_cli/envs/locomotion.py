"""Gym-MuJoCo locomotion: D4RL's normalised score.

score = 100 * (R - R_random) / (R_expert - R_random), with D4RL's reference returns per
environment (the same for its medium, medium-replay and medium-expert datasets).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from didi_cli.errors import UsageError

# (random, expert) episode returns, as D4RL's infos.REF_MIN_SCORE / REF_MAX_SCORE
D4RL_REFERENCE: dict[str, tuple[float, float]] = {
    "halfcheetah": (-280.178953, 12135.0),
    "hopper": (-20.272305, 3234.3),
    "walker2d": (1.629008, 4592.3),
}


def locomotion_name(env_id: str) -> str | None:
    """``HalfCheetah-v4`` / ``halfcheetah-medium-v2`` -> ``halfcheetah``; None if not one."""
    key = env_id.lower().replace("-", "").replace("_", "")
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
