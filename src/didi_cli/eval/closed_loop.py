"""Closed-loop scores: Push episodes as LeRobot and Diffusion Policy report Push-T, and
Kitchen episodes by the tasks they complete.

An episode's score is the maximum over its steps of the env's reward
clip(coverage / 0.95, 0, 1); it succeeds when the coverage reaches 0.95 (the env ends it
there). Beside them: how often an episode stalls (ends unsolved with the agent all but
still over its last steps), and whether skills that plan apart also act apart (the
held-out discriminability of windows of the executed episodes).

A Kitchen episode completes a task when the env's own check (the task's joints within 0.3
of their goal) turns true during it; a skill's main task is the one its episodes complete
most often.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from didi_cli.eval import metrics as M
from didi_cli.eval.rollout import Rollouts

STALL_STEPS = 50  # an unsolved episode stalled if its agent moved less than
STALL_PIXELS = 5.0  # this far over its last STALL_STEPS steps
WINDOW = 32  # steps of each executed window the skill classifier reads
AGENT = slice(0, 2)  # the agent's position in a Push observation

NOTE = (
    "closed loop: {episodes} episodes per skill of at most {steps} steps from {starts};"
    " max_reward: the episode's best reward clip(coverage / 0.95, 0, 1), averaged;"
    " success: coverage reached 0.95, with the 95% interval of its Beta(1 + s, 1 + f)"
    " posterior; stalled: unsolved and the agent moved under {pixels:g} px over its last"
    " {stall} steps; executed_discriminability: held-out accuracy of a fresh linear"
    " classifier on {window}-step windows of the executed states, every {window} steps,"
    " start states split in half"
)


def beta_interval(successes: int, trials: int, level: float = 0.95) -> tuple[float, float]:
    """The equal-tailed ``level`` interval of a success rate's Beta(1 + s, 1 + f)
    posterior (uniform prior), computed on a fine grid (to about 1e-4)."""
    grid = np.linspace(0.0, 1.0, 20001)
    log_pdf = np.zeros_like(grid)
    with np.errstate(divide="ignore"):
        if successes:
            log_pdf += successes * np.log(grid)
        if trials - successes:
            log_pdf += (trials - successes) * np.log1p(-grid)
    pdf = np.exp(log_pdf - log_pdf.max())
    cdf = np.cumsum(pdf)
    cdf /= cdf[-1]
    tail = (1.0 - level) / 2.0
    return float(grid[np.searchsorted(cdf, tail)]), float(grid[np.searchsorted(cdf, 1.0 - tail)])


def max_rewards(r: Rollouts) -> npt.NDArray[np.float64]:
    """(N,): each episode's best step reward."""
    steps = np.arange(r.rewards.shape[1])[None, :] < r.lengths[:, None]
    return np.where(steps, r.rewards, -np.inf).max(axis=1, initial=0.0)


def stalled(r: Rollouts) -> npt.NDArray[np.bool_]:
    """(N,): episodes that ended unsolved with the agent nearly still over their last
    ``STALL_STEPS`` steps."""
    index = np.arange(len(r.lengths))
    last = r.observations[index, r.lengths, AGENT]
    before = r.observations[index, np.maximum(r.lengths - STALL_STEPS, 0), AGENT]
    return (~r.success) & (np.linalg.norm(last - before, axis=-1) < STALL_PIXELS)


def executed_discriminability(
    results: list[Rollouts], std: npt.NDArray[np.floating], stride: int = 4
) -> dict[str, float]:
    """``{"executed_discriminability": ...}``: the held-out discriminability of the executed
    windows, where every skill has some; else empty."""
    if len(results) < 2:
        return {}
    feats, skill, start = executed_windows(results, std, stride)
    if len(np.unique(skill)) < len(results):
        return {}
    accuracy = M.heldout_accuracy(feats, skill, start)
    return {"executed_discriminability": round(accuracy, 6)} if np.isfinite(accuracy) else {}


def executed_windows(
    results: list[Rollouts], std: npt.NDArray[np.floating], stride: int = 4
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """(features, skill, start) of every ``WINDOW``-step window of every skill's episodes,
    taken every ``WINDOW`` steps while the episode runs; episode i of every skill shares
    start i."""
    feats, skill, start = [], [], []
    for k, r in enumerate(results):
        for i, length in enumerate(r.lengths.tolist()):
            for t in range(0, int(length) - WINDOW + 1, WINDOW):
                feats.append(M.skill_features(r.observations[i, t : t + WINDOW], std, stride))
                skill.append(k)
                start.append(i)
    if not feats:
        return np.zeros((0, 0)), np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.stack(feats), np.asarray(skill), np.asarray(start)


def push_scores(
    results: list[Rollouts], std: npt.NDArray[np.floating], stride: int = 4
) -> tuple[dict[str, float], list[dict[str, float]]]:
    """(overall metrics, one entry per skill) of Push episodes, one ``Rollouts`` per skill."""
    best = [max_rewards(r) for r in results]
    still = [stalled(r) for r in results]
    per_skill: list[dict[str, float]] = []
    for r, b, s in zip(results, best, still, strict=True):
        low, high = beta_interval(int(r.success.sum()), len(r.success))
        per_skill.append({
            "max_reward": round(float(b.mean()), 4),
            "success": round(float(r.success.mean()), 4),
            "success_low": round(low, 4),
            "success_high": round(high, 4),
            "stalled": round(float(s.mean()), 4),
        })  # fmt: skip
    success = np.concatenate([r.success for r in results])
    low, high = beta_interval(int(success.sum()), len(success))
    metrics = {
        "max_reward_mean": round(float(np.concatenate(best).mean()), 6),
        "max_reward_min_skill": min(p["max_reward"] for p in per_skill),
        "success_rate": round(float(success.mean()), 6),
        "success_low": round(low, 6),
        "success_high": round(high, 6),
        "stalled_share": round(float(np.concatenate(still).mean()), 6),
    }
    metrics.update(executed_discriminability(results, std, stride))
    return metrics, per_skill


KITCHEN_NOTE = (
    "closed loop: {episodes} episodes per skill of at most {steps} steps from {starts};"
    " completed: share of a skill's episodes in which each task became done by the env's"
    " own check; main_task: the task its episodes complete most often;"
    " kitchen_main_tasks: distinct tasks that are the main task of some skill whose"
    " episodes complete it at least half the time; executed_discriminability as for Push"
)


def kitchen_scores(
    results: list[Rollouts], std: npt.NDArray[np.floating], stride: int = 4
) -> tuple[dict[str, float], list[dict[str, Any]]]:
    """(overall metrics, one entry per skill) of Kitchen episodes, one ``Rollouts`` per
    skill: which of the seven tasks each skill's episodes complete."""
    from didi_cli.envs.kitchen import TASKS, first_completions

    per_skill: list[dict[str, Any]] = []
    main: set[int] = set()
    done_any = np.zeros(len(TASKS), dtype=bool)
    counts = []
    for r in results:
        done = np.stack([
            first_completions(r.observations[i, : length + 1]) >= 0
            for i, length in enumerate(r.lengths.tolist())
        ])  # fmt: skip
        share = done.mean(axis=0)
        best = int(share.argmax())
        done_any |= done.any(axis=0)
        counts.append(done.sum(axis=1))
        if share[best] >= 0.5:
            main.add(best)
        per_skill.append({
            "main_task": TASKS[best] if share[best] > 0 else "none",
            "main_task_share": round(float(share[best]), 4),
            "tasks_per_episode": round(float(counts[-1].mean()), 4),
            "completed": {t: round(float(v), 4) for t, v in zip(TASKS, share, strict=True) if v},
        })  # fmt: skip
    metrics = {
        "kitchen_main_tasks": float(len(main)),
        "kitchen_tasks_done": float(done_any.sum()),
        "tasks_per_episode": round(float(np.concatenate(counts).mean()), 6),
    }
    metrics.update(executed_discriminability(results, std, stride))
    return metrics, per_skill
