"""Several evaluations side by side: one row per (dataset, method), spread over seeds."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from didi_cli.store import Artifact

COMPARED = (
    "diversity",
    "skill_diversity",
    "multimodality",
    "discriminability",
    "in_distribution_ratio",
    "success_rate",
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


def group_key(skills: Artifact) -> tuple[str, str]:
    """(dataset name, method) of a skills artifact: runs that differ only in seed share it."""
    dataset = str(skills.manifest.config.get("dataset", "?")).split("@")[0].removeprefix("dataset/")
    return dataset, str(skills.manifest.config.get("method", "didi"))


def compare(results: list[tuple[Artifact, dict[str, float]]]) -> list[Group]:
    """results: (skills artifact, its evaluation metrics) -> groups in first-seen order."""
    members: dict[tuple[str, str], list[tuple[str, dict[str, float]]]] = {}
    for skills, metrics in results:
        members.setdefault(group_key(skills), []).append((skills.ref, metrics))
    groups = []
    for (dataset, method), runs in members.items():
        mean, std = {}, {}
        for name in COMPARED:
            values = np.array([m[name] for _, m in runs if name in m], dtype=np.float64)
            if len(values):
                mean[name] = round(float(values.mean()), 6)
                std[name] = round(float(values.std(ddof=1)) if len(values) > 1 else 0.0, 6)
        groups.append(Group(dataset, method, tuple(r for r, _ in runs), mean, std))
    return groups


def flat_metrics(groups: list[Group]) -> dict[str, float]:
    """``"<dataset>/<method>/<metric>"`` and ``..._std`` for the contract's flat metrics."""
    out: dict[str, float] = {}
    for g in groups:
        for name, value in g.mean.items():
            out[f"{g.label}/{name}"] = value
            out[f"{g.label}/{name}_std"] = g.std[name]
    return out
