"""``didi stitch`` and ``didi interpolate``: what the skill space does between skills."""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Annotated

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
    stderr,
    stdout,
)
from didi_cli.store import Artifact, Store

if TYPE_CHECKING:  # torch loads only when a command runs, not for --help
    from didi_cli.eval.stitch import StitchConfig, StitchResult

SkillsArg = Annotated[str, typer.Argument(help="Skills reference (or - for stdin).")]
EpisodesOpt = Annotated[
    int | None, typer.Option("--episodes", help="Episodes, one per start state.")
]


def stitch(
    skills: SkillsArg,
    schedule: Annotated[
        str, typer.Option("--schedule", help="SKILL:STEPS,... e.g. 0:40,3:40,0:40.")
    ],
    episodes: EpisodesOpt = None,
    seed: SeedOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    store: StoreOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Switch skills mid-episode on a schedule; check each stretch against its skill."""
    from didi_cli.eval.stitch import StitchConfig
    from didi_cli.eval.stitch import stitch as run

    st = open_store(store)
    artifact = resolve(st, skills)
    conf = cfg.resolve(
        StitchConfig,
        config_file=config,
        sets=tuple(set_ or ()),
        overrides={"episodes": episodes, "seed": seed},
    )
    result = run(st, artifact, schedule, conf)
    published = _publish_stitch(st, artifact, result, conf, schedule)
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
                "video": files.get("stitch.gif"),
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


def _publish_stitch(
    st: Store, artifact: Artifact, result: StitchResult, conf: StitchConfig, schedule: str
) -> Artifact:
    from didi_cli.report.figures import stitch_figure
    from didi_cli.report.video import replay_frames, write_gif

    run = result.rollouts
    observations = [run.observations[e, : run.lengths[e] + 1] for e in range(len(run.lengths))]
    skills = [s.skill for s in result.schedule]
    labels = [
        f"episode {ep['episode']}: "
        + " ".join("ok" if s.get("matched") else "x" for s in ep["stretches"])
        + (" | breakdown" if ep["breakdown"] else "")
        for ep in result.episodes
    ]
    with st.draft("stitch", artifact.manifest.name) as draft:
        stitch_figure(
            draft.dir / "stitch.png",
            observations,
            result.bounds,
            skills,
            env_id=result.env_id,
            labels=labels,
            title=f"{artifact.ref}: schedule {schedule}",
        )
        steps = [s.skill for s in result.schedule for _ in range(s.steps)]
        border = [_rgb(k) for k in steps]
        frames = replay_frames(result.env_id, observations[0], border=border, every=2)
        if frames:
            write_gif(draft.dir / "stitch.gif", frames, fps=5)
        report = {"metrics": result.metrics, "episodes": result.episodes, "notes": result.notes}
        (draft.dir / "report.json").write_text(json.dumps(report, indent=2) + "\n")
        draft.config = {
            **conf.model_dump(mode="json"),
            "skills": artifact.ref,
            "schedule": schedule,
        }
        draft.parents = [artifact.as_parent("skills")]
        draft.metrics = result.metrics
        draft.info = dict(result.notes)
    assert draft.artifact is not None
    return draft.artifact


def _rgb(skill: int) -> tuple[int, int, int]:
    """The skill's tab10 colour, as in the figures."""
    import matplotlib

    r, g, b, _ = matplotlib.colormaps["tab10"](skill % 10)
    return int(r * 255), int(g * 255), int(b * 255)


def interpolate(
    skills: SkillsArg,
    from_: Annotated[int, typer.Option("--from", help="Skill A (alpha 0).")],
    to: Annotated[int, typer.Option("--to", help="Skill B (alpha 1).")],
    steps: Annotated[int, typer.Option("--steps", help="Values of alpha from 0 to 1.")] = 5,
    episodes: EpisodesOpt = None,
    seed: SeedOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    store: StoreOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Blend two skills, z = (1 - alpha) z_A + alpha z_B; does the outcome move from A's to B's?"""
    from didi_cli.eval.interpolate import InterpolateConfig
    from didi_cli.eval.interpolate import interpolate as run
    from didi_cli.report.figures import interpolation_figure

    st = open_store(store)
    artifact = resolve(st, skills)
    conf = cfg.resolve(
        InterpolateConfig,
        config_file=config,
        sets=tuple(set_ or ()),
        overrides={"episodes": episodes, "seed": seed},
    )
    result = run(st, artifact, from_, to, steps, conf)
    with st.draft("interpolation", artifact.manifest.name) as draft:
        interpolation_figure(
            draft.dir / "interpolation.png",
            result.alphas,
            result.progress,
            result.rollouts,
            env_id=result.env_id,
            title=f"{artifact.ref}: skill {from_} -> {to}, "
            f"rank correlation {result.metrics.get('rank_correlation', float('nan')):.2f}",
        )
        report = {
            "metrics": result.metrics,
            "alphas": result.alphas.tolist(),
            "progress": result.progress.round(6).tolist(),
            "notes": result.notes,
        }
        (draft.dir / "report.json").write_text(json.dumps(report, indent=2) + "\n")
        draft.config = {
            **conf.model_dump(mode="json"),
            "skills": artifact.ref,
            "from": from_,
            "to": to,
            "steps": steps,
        }
        draft.parents = [artifact.as_parent("skills")]
        draft.metrics = result.metrics
        draft.info = dict(result.notes)
    assert draft.artifact is not None
    figure = draft.artifact.path / "interpolation.png"
    if json_:
        emit_json(
            {
                "artifact": draft.artifact.ref,
                "skills": artifact.ref,
                "metrics": result.metrics,
                "alphas": report["alphas"],
                "progress": report["progress"],
                "notes": result.notes,
                "figure": str(figure),
            }
        )
        return
    _metrics_table(draft.artifact.ref, result.metrics)
    if "warning" in result.notes:
        stderr.print(f"[yellow]warning:[/yellow] {result.notes['warning']}")
    stdout.print(f"figure: {figure}\nreport: {draft.artifact.ref}")


def _metrics_table(title: str, metrics: dict[str, float]) -> None:
    table = Table("metric", "value", title=title)
    for k, v in metrics.items():
        table.add_row(k, f"{v:.4g}")
    stdout.print(table)
