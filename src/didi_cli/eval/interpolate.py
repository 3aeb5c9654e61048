"""``didi interpolate``: rollouts with z = (1 - alpha) z_A + alpha z_B, alpha from 0 to 1.

The outcome of an episode is where it ends: for Push the block's final pose (x, y, and
the angle as cos/sin, in units of the data's spread), elsewhere the final state minus the
first, in the same units. Per start state, the outcome at each alpha is placed on the line
from A's outcome (alpha 0) to B's (alpha 1): progress = <o - o_A, o_B - o_A> / |o_B - o_A|^2.
The Spearman rank correlation of progress, averaged over start states, with alpha says
whether the behaviour moves from A's to B's as alpha grows.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from pydantic import Field

from didi_cli.config import Config
from didi_cli.data.view import trained_on
from didi_cli.errors import UsageError
from didi_cli.eval import metrics as M
from didi_cli.eval.evaluate import pick_starts
from didi_cli.eval.rollout import ReplanEvery, Rollouts, require_simulator, rollout
from didi_cli.skills import open_behaviour
from didi_cli.store import Artifact, Store


class InterpolateConfig(Config):
    """Settings of ``didi interpolate`` (``--set`` keys)."""

    episodes: int = Field(default=8, gt=0, description="start states, one episode per alpha each")
    starts: Literal["initial", "any"] = Field(
        default="initial", description="start states: episodes' first states, or any state"
    )
    max_steps: int | None = Field(
        default=None, gt=0, description="episode length (default: the env's)"
    )
    replan_every: ReplanEvery = None
    seed: int = Field(default=0, description="random seed")


@dataclass
class InterpolateResult:
    metrics: dict[str, float]
    alphas: npt.NDArray[np.float64]
    progress: npt.NDArray[np.float64]  # (alphas, episodes)
    rollouts: list[Rollouts]  # one per alpha
    notes: dict[str, Any]
    env_id: str


def spearman(x: npt.ArrayLike, y: npt.ArrayLike) -> float:
    """Rank correlation (ties get their mean rank); 0 when either side is constant."""
    rx, ry = _ranks(np.asarray(x, dtype=np.float64)), _ranks(np.asarray(y, dtype=np.float64))
    if rx.std() == 0 or ry.std() == 0:
        return 0.0
    return float(np.corrcoef(rx, ry)[0, 1])


def _ranks(v: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    order = np.argsort(v, kind="stable")
    ranks = np.empty(len(v))
    ranks[order] = np.arange(len(v), dtype=np.float64)
    for value in np.unique(v):  # ties share their mean rank
        tied = v == value
        ranks[tied] = ranks[tied].mean()
    return ranks


def outcomes(
    env_id: str,
    observations: npt.NDArray[np.floating],
    lengths: npt.NDArray[np.integer],
    std: npt.NDArray[np.floating],
) -> tuple[npt.NDArray[np.float64], str]:
    """((episodes, F) where each episode ended, what F is), in units of the data's spread."""
    from didi_cli.envs import push_shape

    idx = np.arange(len(lengths))
    last, first = observations[idx, lengths], observations[:, 0]
    scale = M.std_scale(std)
    if push_shape(env_id) is not None:  # the block's final pose; the angle on the circle
        pos = last[:, 2:4] / scale[2:4]
        angle = np.stack([np.cos(last[:, 4]), np.sin(last[:, 4])], axis=1)
        return np.concatenate(
            [pos, angle], axis=1
        ), "the block's final pose: x, y (data std), cos, sin"
    return np.asarray(
        (last - first) / scale, dtype=np.float64
    ), "final state minus the first (data std)"


def interpolate(
    store: Store, artifact: Artifact, a: int, b: int, steps: int, config: InterpolateConfig
) -> InterpolateResult:
    behaviour = open_behaviour(store, artifact)
    k = behaviour.num_skills
    for name, skill in (("--from", a), ("--to", b)):
        if not 0 <= skill < k:
            raise UsageError(f"{name} {skill} is out of range", hint=f"use 0..{k - 1}")
    if a == b:
        raise UsageError("--from and --to are the same skill", hint="pick two different skills")
    if steps < 3:
        raise UsageError(f"--steps {steps} is too few to rank", hint="use --steps 3 or more")
    view = trained_on(store, artifact)
    env_id = require_simulator(
        view.env_id, view.artifact.ref, "interpolation is judged on rollouts"
    )
    rng = np.random.default_rng(config.seed)
    rows, source = pick_starts(view, 1, config.starts, config.episodes, rng)
    starts = view.episodes.observations[rows]
    std = view.episodes.observations.std(axis=0)
    alphas = np.linspace(0.0, 1.0, steps)
    eye = np.eye(k)
    runs, ends, what = [], [], ""
    for alpha in alphas:
        z = (1 - alpha) * eye[a] + alpha * eye[b]
        r = rollout(
            behaviour, z, env_id, starts, max_steps=config.max_steps, seed=config.seed,
            replan_every=config.replan_every,
        )  # fmt: skip
        runs.append(r)
        end, what = outcomes(env_id, r.observations, r.lengths, std)
        ends.append(end)
    out = np.stack(ends)  # (alphas, episodes, F)
    span = out[-1] - out[0]
    gap = (span**2).sum(-1)  # how far apart A's and B's outcomes are, per start state
    progress = ((out - out[0]) * span).sum(-1) / np.maximum(gap, 1e-12)
    apart = np.sqrt(gap) > 0.1  # start states where A and B end measurably apart
    per_start = [spearman(alphas, progress[:, e]) for e in np.flatnonzero(apart)]
    metrics = {
        "outcome_gap": round(float(np.sqrt(gap).mean()), 6),
        "episodes": float(len(rows)),
        "episodes_apart": float(apart.sum()),
        "from": float(a),
        "to": float(b),
    }
    if per_start:  # no rank where A and B end alike from every start state
        metrics["rank_correlation"] = round(float(np.mean(per_start)), 6)
        metrics["rank_correlation_of_mean"] = round(spearman(alphas, progress[:, apart].mean(1)), 6)
    notes = {
        "starts": f"{config.starts} states, {source}",
        "outcome": what,
        "rank_correlation": "Spearman of progress against alpha per start state where A and B"
        " end more than 0.1 apart, averaged",
    }
    if not per_start:
        notes["warning"] = (
            f"skills {a} and {b} end within 0.1 data std of each other from every start"
            " state: nothing to rank; pick two skills whose outcomes differ"
        )
    return InterpolateResult(metrics, alphas, progress, runs, notes, env_id)
