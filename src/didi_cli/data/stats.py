"""Summaries of a dataset for its manifest: counts, dimensions, per-dimension statistics."""

from __future__ import annotations

from typing import Any

import numpy as np

from didi_cli.data.episodes import Episodes, EvalLabels

BLOCK = 1 << 18  # rows at a time: statistics in float64 without a float64 copy of the data


def _per_dim(values: np.ndarray) -> dict[str, list[float]]:
    """Mean, std, min and max per column, in float64, block by block (the blocks' means
    and squared deviations merged exactly, Chan et al.'s pairwise update)."""
    n, mean, m2 = 0, np.zeros(values.shape[1]), np.zeros(values.shape[1])
    low = np.full(values.shape[1], np.inf)
    high = np.full(values.shape[1], -np.inf)
    for a in range(0, len(values), BLOCK):
        block = values[a : a + BLOCK].astype(np.float64)
        k, block_mean = len(block), block.mean(axis=0)
        block_m2 = ((block - block_mean) ** 2).sum(axis=0)
        delta = block_mean - mean
        mean = mean + delta * k / (n + k)
        m2 = m2 + block_m2 + delta**2 * n * k / (n + k)
        n += k
        low, high = np.minimum(low, block.min(axis=0)), np.maximum(high, block.max(axis=0))
    std = np.sqrt(m2 / max(n, 1))
    return {
        "mean": [round(float(v), 6) for v in mean],
        "std": [round(float(v), 6) for v in std],
        "min": [round(float(v), 6) for v in low],
        "max": [round(float(v), 6) for v in high],
    }


def summarize(
    episodes: Episodes, labels: EvalLabels | None = None, env_id: str | None = None
) -> tuple[dict[str, float], dict[str, Any]]:
    """Returns (metrics: flat numbers, info: per-dimension statistics and label counts).

    For a locomotion env, D4RL normalised scores of the episode returns too, and with labels,
    how good each behaviour's episodes are.
    """
    from didi_cli.envs.locomotion import locomotion_name, normalized_score

    lengths = np.diff(np.concatenate([[0], episodes.episode_ends]))
    returns = np.add.reduceat(episodes.rewards.astype(np.float64), episodes.episode_starts)
    metrics: dict[str, float] = {
        "episodes": float(episodes.num_episodes),
        "transitions": float(episodes.num_transitions),
        "obs_dim": float(episodes.obs_dim),
        "act_dim": float(episodes.act_dim),
        "terminals": float(episodes.terminals.sum()),
        "timeouts": float(episodes.timeouts.sum()),
        "episode_length_min": float(lengths.min()),
        "episode_length_mean": round(float(lengths.mean()), 4),
        "episode_length_max": float(lengths.max()),
        "return_mean": round(float(returns.mean()), 6),
        "return_std": round(float(returns.std()), 6),
        "return_min": round(float(returns.min()), 6),
        "return_median": round(float(np.median(returns)), 6),
        "return_max": round(float(returns.max()), 6),
    }
    info: dict[str, Any] = {
        "stats": {
            "observations": _per_dim(episodes.observations),
            "actions": _per_dim(episodes.actions),
        }
    }
    env = env_id if locomotion_name(env_id) is not None else None
    if env is not None:
        score = normalized_score(env, returns)
        metrics["normalized_score_mean"] = round(float(score.mean()), 4)
        metrics["normalized_score_median"] = round(float(np.median(score)), 4)
    if labels is not None:
        counts = np.bincount(labels.mode, minlength=len(labels.names))
        metrics["modes"] = float((counts > 0).sum())  # a name may go unused (kitchen-mix's)
        info["eval_labels"] = {
            "key": "infos/mode",
            "names": list(labels.names),
            "transitions_per_mode": [int(c) for c in counts],
            "note": "for evaluation only; training never reads it",
        }
        ep_mode = labels.mode[episodes.episode_starts]
        per_mode = {}
        for j, name in enumerate(labels.names):
            mine = returns[ep_mode == j]
            if len(mine) == 0:
                continue
            row = {
                "episodes": len(mine),
                "return_mean": round(float(mine.mean()), 3),
                "return_median": round(float(np.median(mine)), 3),
                "return_min": round(float(mine.min()), 3),
                "return_max": round(float(mine.max()), 3),
            }
            if env is not None:
                row["normalized_score_mean"] = round(float(normalized_score(env, mine).mean()), 3)
            per_mode[name] = row
        info["eval_labels"]["episodes_per_mode"] = per_mode
    return metrics, info
