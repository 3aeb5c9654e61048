"""A fine-tuning run: a skill library, a suite of downstream Push tasks, the tuning and
the fresh scoring episodes, and what it found per task."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from didi_cli.envs import PUSH_ENV_IDS
from didi_cli.errors import UsageError
from didi_cli.finetune.search import FinetuneConfig, Tuned, evaluate_tuned, finetune
from didi_cli.finetune.tasks import PushTask, push_tasks
from didi_cli.skills import Skills, open_behaviour
from didi_cli.store import Artifact, Store

TASK_SHAPES = {"push-t": "T", "push-f": "F", "push-7": "7"}


def parse_task(text: str) -> tuple[str, int | None]:
    """``push-t`` (all tasks) or ``push-t:7`` (task 7) -> (shape, index)."""
    name, _, index = text.partition(":")
    if name not in TASK_SHAPES or (index and not index.isdigit()):
        raise UsageError(
            f"--task '{text}' is not a downstream task",
            hint=f"use {', '.join(TASK_SHAPES)}, optionally with :INDEX (push-t:7)",
        )
    return TASK_SHAPES[name], int(index) if index else None


@dataclass(frozen=True)
class FinetuneRun:
    name: str  # the artifact name it publishes under
    tasks: list[PushTask]
    tuned: Tuned
    metrics: dict[str, float]
    per_task: list[dict[str, Any]]


def run_finetune(
    store: Store,
    artifact: Artifact,
    task: str,
    config: FinetuneConfig,
    *,
    tasks: int = 50,
    task_seed: int = 0,
) -> FinetuneRun:
    """Tunes z (or the single policy) on each task of the suite and scores it on a fresh
    episode per task."""
    shape, index = parse_task(task)
    library = open_behaviour(store, artifact)
    if not isinstance(library, Skills):
        raise UsageError(
            f"{artifact.ref} plans (method diffuser): there is no z or policy to tune",
            hint="fine-tune a distilled skills artifact",
        )
    if library.env_id != PUSH_ENV_IDS[shape]:
        raise UsageError(
            f"{artifact.ref} acts in {library.env_id or 'no simulator'}, not {PUSH_ENV_IDS[shape]}",
            hint=f"fine-tune skills trained on push-{shape.lower()} data",
        )
    if config.tune == "z" and library.num_skills < 2:
        raise UsageError(
            f"{artifact.ref} has one skill: tuning z changes nothing", hint="use --tune policy"
        )
    if config.tune == "policy" and library.num_skills != 1:
        raise UsageError(
            f"{artifact.ref} has {library.num_skills} skills; --tune policy tunes one policy",
            hint="tune z, or pass a method=single artifact",
        )
    suite = push_tasks(shape, tasks, task_seed)
    if index is not None and index >= len(suite):
        raise UsageError(f"task {index} is out of range", hint=f"use 0..{len(suite) - 1}")
    chosen = suite if index is None else [suite[index]]
    tuned = finetune(library, chosen, config)
    success = evaluate_tuned(library, chosen, tuned, config)
    budget = f"{config.mode}{config.episodes if config.mode == 'rl' else config.demos}"
    metrics = {
        "success_rate": round(float(success.mean()), 6),
        "tasks": float(len(chosen)),
        "found_while_tuning": round(float(tuned.found.mean()), 6),
        "episodes_used_mean": round(float(tuned.episodes_used.mean()), 6),
    }
    per_task = [
        {
            **t.to_json(),
            "success": bool(s),
            "found_while_tuning": bool(f),
            "episodes_used": int(u),
            **({"z": np.round(tuned.z[i], 6).tolist()} if tuned.z is not None else {}),
        }
        for i, (t, s, f, u) in enumerate(
            zip(chosen, success, tuned.found, tuned.episodes_used, strict=True)
        )
    ]
    name = f"{artifact.manifest.name}-{task.replace(':', '-')}-{config.tune}-{budget}"
    return FinetuneRun(name, chosen, tuned, metrics, per_task)
