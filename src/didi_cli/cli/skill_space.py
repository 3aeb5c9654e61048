"""``didi stitch`` and ``didi interpolate``: what the skill space does between skills."""

from __future__ import annotations

from typing import Annotated, Any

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
    stderr,
    stdout,
)
from didi_cli.runtime import set_threads

SkillsArg = Annotated[str, typer.Argument(help="Skills reference (or - for stdin).")]


def _episodes(default: int) -> Any:
    return typer.Option("--episodes", help=f"Episodes, one per start state (default: {default}).")


def _stitch_config() -> type[BaseModel]:
    from didi_cli.eval.stitch import StitchConfig

    return StitchConfig


def stitch(
    skills: SkillsArg,
    schedule: Annotated[
        str, typer.Option("--schedule", help="SKILL:STEPS,... e.g. 0:40,3:40,0:40.")
    ],
    episodes: Annotated[int | None, _episodes(16)] = None,
    seed: SeedOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    store: StoreOpt = None,
    show_config: Annotated[bool, show_config_option(_stitch_config)] = False,
    threads: ThreadsOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Switch skills mid-episode on a schedule; check each stretch against its skill."""
    from didi_cli.eval.stitch import StitchConfig
    from didi_cli.report.publish import publish_stitch

    set_threads(threads)
    st = open_store(store, [skills])
    artifact = resolve(st, skills)
    conf = cfg.resolve(
        StitchConfig,
        config_file=config,
        sets=tuple(set_ or ()),
        overrides={"episodes": episodes, "seed": seed},
    )
    published, result = publish_stitch(st, artifact, schedule, conf)
    files = {name: str(published.path / name) for name in published.manifest.files}
    if json_:
        emit_json(
            {
                "artifact": published.ref,
                "skills": artifact.ref,
                "metrics": result.metrics,
                "episodes": result.episodes,
                "notes": result.notes,
                "figure": files.get("stitch.png"),
                "video": files.get("stitch.mp4") or files.get("stitch.gif"),
            }
        )
        return
    _metrics_table(published.ref, result.metrics)
    table = Table(
        "episode", *(f"{s.skill}:{s.steps}" for s in result.schedule), "max jump", "breakdown"
    )
    for ep in result.episodes:
        cells = [
            f"as {s['classified_as']} ({s['window_agreement']:.0%})" if s["reached"] else "-"
            for s in ep["stretches"]
        ]
        jump = max((j["ratio"] for j in ep["switches"]), default=0.0)
        table.add_row(str(ep["episode"]), *cells, f"{jump:.2f}x", ep["breakdown"] or "none")
    stdout.print(table)
    stdout.print(f"figure: {files.get('stitch.png')}\nreport: {published.ref}")


def _interpolate_config() -> type[BaseModel]:
    from didi_cli.eval.interpolate import InterpolateConfig

    return InterpolateConfig


def interpolate(
    skills: SkillsArg,
    from_: Annotated[int, typer.Option("--from", help="Skill A (alpha 0).")],
    to: Annotated[int, typer.Option("--to", help="Skill B (alpha 1).")],
    steps: Annotated[int, typer.Option("--steps", help="Values of alpha from 0 to 1.")] = 5,
    episodes: Annotated[int | None, _episodes(8)] = None,
    seed: SeedOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    store: StoreOpt = None,
    show_config: Annotated[bool, show_config_option(_interpolate_config)] = False,
    threads: ThreadsOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Blend two skills, z = (1 - alpha) z_A + alpha z_B; does the outcome move from A's to B's?"""
    from didi_cli.eval.interpolate import InterpolateConfig
    from didi_cli.report.publish import publish_interpolation

    set_threads(threads)
    st = open_store(store, [skills])
    artifact = resolve(st, skills)
    conf = cfg.resolve(
        InterpolateConfig,
        config_file=config,
        sets=tuple(set_ or ()),
        overrides={"episodes": episodes, "seed": seed},
    )
    published, result = publish_interpolation(st, artifact, from_, to, steps, conf)
    figure = published.path / "interpolation.png"
    if json_:
        emit_json(
            {
                "artifact": published.ref,
                "skills": artifact.ref,
                "metrics": result.metrics,
                "alphas": result.alphas.tolist(),
                "progress": result.progress.round(6).tolist(),
                "notes": result.notes,
                "figure": str(figure),
            }
        )
        return
    _metrics_table(published.ref, result.metrics)
    if "warning" in result.notes:
        stderr.print(f"[yellow]warning:[/yellow] {result.notes['warning']}")
    stdout.print(f"figure: {figure}\nreport: {published.ref}")


def _metrics_table(title: str, metrics: dict[str, float]) -> None:
    table = Table("metric", "value", title=title)
    for k, v in metrics.items():
        table.add_row(k, f"{v:.4g}")
    stdout.print(table)
