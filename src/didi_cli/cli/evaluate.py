"""``didi evaluate``."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from pydantic import BaseModel
from rich.markup import escape
from rich.table import Table

from didi_cli import config as cfg
from didi_cli.cli.common import (
    ConfigOpt,
    JsonOpt,
    LoggerOpt,
    SeedOpt,
    SetOpt,
    StoreOpt,
    ThreadsOpt,
    emit_json,
    open_store,
    resolve,
    show_config_option,
    stderr,
    stdout,
    watch,
)
from didi_cli.errors import DidiError, UsageError
from didi_cli.runtime import set_threads
from didi_cli.store import Artifact, Store

if TYPE_CHECKING:  # torch loads only when a command runs, not for --help
    from didi_cli.report.publish import Comparison


def _eval_config() -> type[BaseModel]:
    from didi_cli.eval.evaluate import EvalConfig

    return EvalConfig


def evaluate(
    skills: Annotated[
        list[str],
        typer.Argument(help="Skills reference(s) (or - for stdin); several give a comparison."),
    ],
    metric: Annotated[
        list[str] | None, typer.Option("--metric", help="Only these metrics (repeatable).")
    ] = None,
    starts: Annotated[
        str | None,
        typer.Option(
            "--starts", help="initial | any: where start states come from (default: initial)."
        ),
    ] = None,
    samples: Annotated[
        int | None, typer.Option("--samples", help="Start states M (default: 64).")
    ] = None,
    episodes: Annotated[
        int | None,
        typer.Option("--episodes", help="Closed-loop episodes per skill (default: 4)."),
    ] = None,
    rollouts: Annotated[
        bool, typer.Option("--rollouts", help="Record the rollouts in the export.")
    ] = False,
    export: Annotated[
        Path | None, typer.Option("--export", help="Write generated behaviour to FILE.h5.")
    ] = None,
    seed: SeedOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    store: StoreOpt = None,
    show_config: Annotated[bool, show_config_option(_eval_config)] = False,
    threads: ThreadsOpt = None,
    logger: LoggerOpt = "csv",
    json_: JsonOpt = False,
) -> None:
    """Measure skills: diversity, discriminability, in-distribution score, rollouts; draw them."""

    from didi_cli.eval.evaluate import EvalConfig
    from didi_cli.report.publish import context_of, publish_comparison, publish_evaluation

    if export is not None and not export.parent.is_dir():
        raise UsageError(
            f"--export {export}: the directory {export.parent} does not exist",
            hint="create it, or export to a path in an existing directory",
        )
    set_threads(threads)
    st = open_store(store, skills)
    artifacts = [resolve(st, ref) for ref in skills]
    conf = cfg.resolve(
        EvalConfig,
        config_file=config,
        sets=tuple(set_ or ()),
        overrides={"starts": starts, "samples": samples, "episodes": episodes, "seed": seed},
    )
    if rollouts and conf.episodes == 0:
        conf = conf.model_copy(update={"episodes": 4})
    wanted = set(metric) if metric else None
    watch(st, logger)
    if len(artifacts) > 1:
        if export is not None:
            raise UsageError(
                "--export writes one skills artifact's behaviour",
                hint="evaluate the one to export on its own",
            )
        done = publish_comparison(st, artifacts, conf, wanted)
        for skills_artifact, each in zip(artifacts, done.evaluations, strict=True):
            _log(logger, st, skills_artifact, each.manifest.metrics)
        _print_comparison(done, json_)
        return
    evaluation, result = publish_evaluation(st, artifacts[0], conf, wanted, export_to=export)
    _log(logger, st, artifacts[0], result.metrics)
    figure = evaluation.path / "skills.png"
    loop = evaluation.path / "closed_loop.png"
    loop_figure = str(loop) if loop.exists() else None
    if json_:
        emit_json(
            {
                "artifact": evaluation.ref,
                "skills": artifacts[0].ref,
                "metrics": result.metrics,
                "per_skill": result.per_skill,
                "figure": str(figure),
                "closed_loop_figure": loop_figure,
                "videos": [
                    str(evaluation.path / name)
                    for name in evaluation.manifest.files
                    if name.startswith("skill-") and name.endswith((".mp4", ".gif"))
                ],
                "export": str(export) if export else None,
                "notes": result.notes,
                **context_of(result),
            }
        )
        return
    table = Table("metric", "value", title=f"{artifacts[0].ref}  ({result.notes['feature_space']})")
    for k, v in result.metrics.items():
        table.add_row(k, f"{v:.4g}")
    stdout.print(table)
    skill_table = Table(*result.per_skill[0].keys())
    for p in result.per_skill:
        skill_table.add_row(*(str(v) for v in p.values()))
    stdout.print(skill_table)
    for key, note in result.notes.items():
        if isinstance(note, str) and note.startswith("skipped"):
            stdout.print(f"{key}: {note}")
    stdout.print(f"figure: {figure}\nreport: {evaluation.ref}")
    if loop_figure:
        stdout.print(f"closed loop: {loop_figure}")


def _log(logger: str, store: Store, skills: Artifact, metrics: dict[str, float]) -> None:
    """The evaluation to the dashboard; it is published already, so a failure there is a
    warning on stderr and the command still reports its artifact."""
    from didi_cli.train.loggers import log_evaluation

    try:
        log_evaluation(logger, store, skills, metrics)
    except DidiError as exc:
        stderr.print(f"[yellow]warning:[/yellow] {escape(exc.one_line())}", soft_wrap=True)


def _print_comparison(done: Comparison, json_: bool) -> None:
    from didi_cli.eval.compare import COMPARED, flat_metrics

    figure = done.artifact.path / "comparison.png"
    if json_:
        emit_json(
            {
                "artifact": done.artifact.ref,
                "metrics": flat_metrics(done.groups),
                "groups": [asdict(g) for g in done.groups],
                "evaluations": [e.ref for e in done.evaluations],
                "figure": str(figure),
            }
        )
        return
    table = Table("dataset", "method", "runs", *COMPARED, title="mean ± std over runs")
    for g in done.groups:
        cells = [_mean_std(g.mean.get(k), g.std.get(k), len(g.runs)) for k in COMPARED]
        table.add_row(g.dataset, g.method, str(len(g.runs)), *cells)
    stdout.print(table)
    stdout.print(f"figure: {figure}\nreport: {done.artifact.ref}")


def _mean_std(mean: float | None, std: float | None, runs: int) -> str:
    if mean is None:
        return ""
    return f"{mean:.3g}" if runs == 1 or std is None else f"{mean:.3g} ± {std:.2g}"
