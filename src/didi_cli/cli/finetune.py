"""``didi finetune``: adapt a skill library to downstream Push tasks."""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Annotated

import numpy as np
import typer
from rich.table import Table

from didi_cli import config as cfg
from didi_cli.cli.common import (
    ConfigOpt,
    JsonOpt,
    SeedOpt,
    SetOpt,
    StoreOpt,
    emit_json,
    open_store,
    resolve,
    stdout,
)
from didi_cli.errors import UsageError
from didi_cli.store import Artifact, Store

if TYPE_CHECKING:  # torch loads only when a command runs, not for --help
    from didi_cli.finetune.search import FinetuneConfig, Tuned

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


def finetune(
    skills: Annotated[str, typer.Argument(help="Skills reference (or - for stdin).")],
    task: Annotated[str, typer.Option("--task", help="push-t | push-f | push-7 [:INDEX].")],
    mode: Annotated[str | None, typer.Option("--mode", help="rl | il.")] = None,
    episodes: Annotated[
        int | None, typer.Option("--episodes", help="rl: interactions per task.")
    ] = None,
    demos: Annotated[int | None, typer.Option("--demos", help="il: demonstrations.")] = None,
    tune: Annotated[
        str | None, typer.Option("--tune", help="z (default) | policy (default for single).")
    ] = None,
    tasks: Annotated[int, typer.Option("--tasks", min=1, help="Tasks in the suite.")] = 50,
    task_seed: Annotated[int, typer.Option("--task-seed", help="Seed of the suite.")] = 0,
    seed: SeedOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    store: StoreOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Tune only z (policy frozen), or a whole policy, on tasks with obstacles; report success."""
    from didi_cli.envs import PUSH_ENV_IDS
    from didi_cli.finetune.search import FinetuneConfig, evaluate_tuned
    from didi_cli.finetune.search import finetune as run
    from didi_cli.finetune.tasks import push_tasks
    from didi_cli.skills import Skills

    shape, index = parse_task(task)
    st = open_store(store)
    artifact = resolve(st, skills)
    single = artifact.manifest.config.get("method") == "single"
    conf = cfg.resolve(
        FinetuneConfig,
        config_file=config,
        sets=tuple(set_ or ()),
        overrides={
            "mode": mode,
            "episodes": episodes,
            "demos": demos,
            "seed": seed,
            "tune": tune or ("policy" if single else None),
        },
    )
    from didi_cli.skills import open_behaviour

    library = open_behaviour(st, artifact)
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
    if conf.tune == "z" and library.num_skills < 2:
        raise UsageError(
            f"{artifact.ref} has one skill: tuning z changes nothing",
            hint="use --tune policy",
        )
    if conf.tune == "policy" and library.num_skills != 1:
        raise UsageError(
            f"{artifact.ref} has {library.num_skills} skills; --tune policy tunes one policy",
            hint="tune z, or pass a method=single artifact",
        )
    suite = push_tasks(shape, tasks, task_seed)
    chosen = suite if index is None else [suite[_check_index(index, len(suite))]]
    tuned = run(library, chosen, conf)
    success = evaluate_tuned(library, chosen, tuned, conf)
    budget = f"{conf.mode}{conf.episodes if conf.mode == 'rl' else conf.demos}"
    name = f"{artifact.manifest.name}-{task.replace(':', '-')}-{conf.tune}-{budget}"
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
    published = _publish(st, artifact, name, conf, task, task_seed, tasks, metrics, per_task, tuned)
    if json_:
        emit_json({"artifact": published.ref, "skills": artifact.ref, "metrics": metrics})
        return
    table = Table("metric", "value", title=published.ref)
    for k, v in metrics.items():
        table.add_row(k, f"{v:.4g}")
    stdout.print(table)


def _check_index(index: int, count: int) -> int:
    if index >= count:
        raise UsageError(f"task {index} is out of range", hint=f"use 0..{count - 1}")
    return index


def _publish(
    st: Store,
    artifact: Artifact,
    name: str,
    conf: FinetuneConfig,
    task: str,
    task_seed: int,
    tasks: int,
    metrics: dict[str, float],
    per_task: list[dict[str, object]],
    tuned: Tuned,
) -> Artifact:
    from didi_cli.models.weights import save_torch

    with st.draft("finetune", name) as draft:
        (draft.dir / "results.json").write_text(json.dumps(per_task, indent=1) + "\n")
        if tuned.z is not None:
            np.save(draft.dir / "z.npy", tuned.z)
        elif tuned.weights is not None and len(tuned.weights) == 1 and tuned.weights[0]:
            save_torch(tuned.weights[0], draft.dir / "policy.pt")
        draft.config = {
            **conf.model_dump(mode="json"),
            "skills": artifact.ref,
            "task": task,
            "task_seed": task_seed,
            "tasks": tasks,
        }
        draft.parents = [artifact.as_parent("skills")]
        draft.metrics = metrics
        draft.info = {"env": artifact.manifest.info.get("env")}
    assert draft.artifact is not None
    return draft.artifact
