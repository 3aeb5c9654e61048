"""Summaries of a dataset for its manifest: counts, dimensions, per-dimension statistics."""

from __future__ import annotations

from typing import Any

import numpy as np

from didi_cli.data.episodes import Episodes, EvalLabels


def _per_dim(values: np.ndarray) -> dict[str, list[float]]:
    as64 = values.astype(np.float64)
    return {
        "mean": [round(float(v), 6) for v in as64.mean(axis=0)],
        "std": [round(float(v), 6) for v in as64.std(axis=0)],
        "min": [round(float(v), 6) for v in as64.min(axis=0)],
        "max": [round(float(v), 6) for v in as64.max(axis=0)],
    }


def summarize(
    episodes: Episodes, labels: EvalLabels | None = None
) -> tuple[dict[str, float], dict[str, Any]]:
    """Returns (metrics: flat numbers, info: per-dimension statistics and label counts)."""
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
    if labels is not None:
        counts = np.bincount(labels.mode, minlength=len(labels.names))
        metrics["modes"] = float(len(counts))
        info["eval_labels"] = {
            "key": "infos/mode",
            "names": list(labels.names),
            "transitions_per_mode": [int(c) for c in counts],
            "note": "for evaluation only; training never reads it",
        }
    return metrics, info
