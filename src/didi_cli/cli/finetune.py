"""``didi finetune``: adapt a skill library to downstream Push tasks."""

from __future__ import annotations

from typing import Annotated

import typer
from pydantic import BaseModel
from rich.table import Table

from didi_cli import config as cfg
from didi_cli.cli.common import (
    ConfigOpt,
    JsonOpt,
    SeedOpt,
    SetOpt,
    StoreOpt,
    ThreadsOpt,
    emit_json,
    open_store,
    resolve,
    show_config_option,
    stdout,
)
from didi_cli.runtime import set_threads


def _finetune_config() -> type[BaseModel]:
    from didi_cli.finetune.search import FinetuneConfig

    return FinetuneConfig


def finetune(
    skills: Annotated[str, typer.Argument(help="Skills reference (or - for stdin).")],
    task: Annotated[str, typer.Option("--task", help="push-t | push-f | push-7 [:INDEX].")],
    mode: Annotated[str | None, typer.Option("--mode", help="rl | il (default: rl).")] = None,
    episodes: Annotated[
        int | None, typer.Option("--episodes", help="rl: interactions per task (default: 10).")
    ] = None,
    demos: Annotated[
        int | None, typer.Option("--demos", help="il: demonstrations (default: 1).")
    ] = None,
    tune: Annotated[
        str | None,
        typer.Option("--tune", help="z | policy (default: z; policy for a single policy)."),
    ] = None,
    tasks: Annotated[int, typer.Option("--tasks", min=1, help="Tasks in the suite.")] = 50,
    task_seed: Annotated[int, typer.Option("--task-seed", help="Seed of the suite.")] = 0,
    seed: SeedOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    store: StoreOpt = None,
    show_config: Annotated[bool, show_config_option(_finetune_config)] = False,
    threads: ThreadsOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Tune only z (policy frozen), or a whole policy, on tasks with obstacles; report success."""
    from didi_cli.finetune.run import parse_task
    from didi_cli.finetune.search import FinetuneConfig
    from didi_cli.report.publish import publish_finetune

    parse_task(task)  # a bad --task is refused before the store is opened
    set_threads(threads)
    st = open_store(store, [skills])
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
    published, run = publish_finetune(st, artifact, task, conf, tasks=tasks, task_seed=task_seed)
    if json_:
        emit_json({"artifact": published.ref, "skills": artifact.ref, "metrics": run.metrics})
        return
    table = Table("metric", "value", title=published.ref)
    for k, v in run.metrics.items():
        table.add_row(k, f"{v:.4g}")
    stdout.print(table)
