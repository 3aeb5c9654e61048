"""Several evaluations side by side: one row per (dataset, method), spread over seeds."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from didi_cli.store import Artifact

COMPARED = (
    "diversity",
    "skill_diversity",
    "multimodality",
    "discriminability",
    "in_distribution_ratio",
    "mode_coverage",  # only where the data has infos/mode labels (evaluation only)
    "success_rate",
    "executed_discriminability",  # closed loop: do skills that plan apart act apart
    "kitchen_main_tasks",  # Kitchen only
    "tasks_per_episode",
)


@dataclass(frozen=True)
class Group:
    dataset: str
    method: str
    runs: tuple[str, ...]  # skills references
    mean: dict[str, float]
    std: dict[str, float]  # sample standard deviation over runs (0 for a single run)

    @property
    def label(self) -> str:
        return f"{self.dataset}/{self.method}"


def group_key(skills: Artifact) -> tuple[str, str, str]:
    """(dataset name, method, the rest of the config): runs that differ only in seed share it.

    The prior and guide references are left out too: a prior (or DIDI guide) trained
    per seed is part of that seed's run.
    """
    config = skills.manifest.config
    dataset = str(config.get("dataset", "?")).split("@")[0].removeprefix("dataset/")
    rest = {k: v for k, v in config.items() if k not in ("seed", "dataset", "prior", "guide")}
    return dataset, str(config.get("method", "didi")), json.dumps(rest, sort_keys=True)


def compare(results: list[tuple[Artifact, dict[str, float]]]) -> list[Group]:
    """results: (skills artifact, its evaluation metrics) -> groups in first-seen order.

    Two groups of one method with different settings are told apart by the name of
    their first run's artifact: ``didi (skills/h7)``.
    """
    members: dict[tuple[str, str, str], list[tuple[Artifact, dict[str, float]]]] = {}
    for skills, metrics in results:
        members.setdefault(group_key(skills), []).append((skills, metrics))
    methods = [(dataset, method) for dataset, method, _ in members]
    groups = []
    for (dataset, method, _), runs in members.items():
        if methods.count((dataset, method)) > 1:
            method = f"{method} ({runs[0][0].manifest.kind}/{runs[0][0].manifest.name})"
        mean, std = {}, {}
        for name in COMPARED:
            values = np.array([m[name] for _, m in runs if name in m], dtype=np.float64)
            if len(values):
                mean[name] = round(float(values.mean()), 6)
                std[name] = round(float(values.std(ddof=1)) if len(values) > 1 else 0.0, 6)
        groups.append(Group(dataset, method, tuple(a.ref for a, _ in runs), mean, std))
    return groups


def flat_metrics(groups: list[Group]) -> dict[str, float]:
    """``"<dataset>/<method>/<metric>"`` and ``..._std`` for the contract's flat metrics."""
    out: dict[str, float] = {}
    for g in groups:
        for name, value in g.mean.items():
            out[f"{g.label}/{name}"] = value
            out[f"{g.label}/{name}_std"] = g.std[name]
    return out
