"""``didi evaluate``."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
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
    stdout,
)
from didi_cli.errors import UsageError
from didi_cli.store import Artifact, Store

if TYPE_CHECKING:  # torch loads only when a command runs, not for --help
    from didi_cli.eval.evaluate import EvalConfig, Evaluation


def evaluate(
    skills: Annotated[
        list[str],
        typer.Argument(help="Skills reference(s) (or - for stdin); several give a comparison."),
    ],
    metric: Annotated[
        list[str] | None, typer.Option("--metric", help="Only these metrics (repeatable).")
    ] = None,
    starts: Annotated[
        str | None, typer.Option("--starts", help="initial | any: where start states come from.")
    ] = None,
    samples: Annotated[int | None, typer.Option("--samples", help="Start states M.")] = None,
    episodes: Annotated[
        int | None, typer.Option("--episodes", help="Closed-loop episodes per skill.")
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
    json_: JsonOpt = False,
) -> None:
    """Measure skills: diversity, discriminability, in-distribution score, rollouts; draw them."""

    from didi_cli.eval.evaluate import EvalConfig
    from didi_cli.eval.evaluate import evaluate as run
    from didi_cli.eval.evaluate import export as write_export

    if export is not None and not export.parent.is_dir():
        raise UsageError(
            f"--export {export}: the directory {export.parent} does not exist",
            hint="create it, or export to a path in an existing directory",
        )
    st = open_store(store)
    artifacts = [resolve(st, ref) for ref in skills]
    conf = cfg.resolve(
        EvalConfig,
        config_file=config,
        sets=tuple(set_ or ()),
        overrides={"starts": starts, "samples": samples, "episodes": episodes, "seed": seed},
    )
    if rollouts and conf.episodes == 0:
        conf = conf.model_copy(update={"episodes": 4})
    if len(artifacts) > 1:
        if export is not None:
            raise UsageError(
                "--export writes one skills artifact's behaviour",
                hint="evaluate the one to export on its own",
            )
        _compare(st, artifacts, conf, metric, json_)
        return
    artifact = artifacts[0]
    result = run(st, artifact, conf, set(metric) if metric else None)
    if export is not None:
        write_export(
            export,
            result,
            artifact.ref,
            result.notes["dataset"],
            int(artifact.manifest.config["obs_dim"]),
        )
    evaluation = _publish(st, artifact, result, conf, metric)
    figure = evaluation.path / "skills.png"
    if json_:
        emit_json(
            {
                "artifact": evaluation.ref,
                "skills": artifact.ref,
                "metrics": result.metrics,
                "per_skill": result.per_skill,
                "figure": str(figure),
                "export": str(export) if export else None,
                "notes": result.notes,
            }
        )
        return
    table = Table("metric", "value", title=f"{artifact.ref}  ({result.notes['feature_space']})")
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


def _publish(
    st: Store, artifact: Artifact, result: Evaluation, conf: EvalConfig, metric: list[str] | None
) -> Artifact:
    """Publishes evaluation/NAME: the figure, report.json, and the metrics in the manifest."""
    from didi_cli.report.figures import skills_figure

    with st.draft("evaluation", artifact.manifest.name) as draft:
        labels = [_label(p) for p in result.per_skill]
        skills_figure(
            draft.dir / "skills.png",
            result.segments,
            env_id=result.notes.get("env") or artifact.manifest.info.get("env"),
            rollouts=result.rollouts or None,
            labels=labels,
            title=f"{artifact.ref}: {result.notes['starts']}",
        )
        _clips(draft.dir, result, conf.clip_steps)
        report = {"metrics": result.metrics, "per_skill": result.per_skill, "notes": result.notes}
        (draft.dir / "report.json").write_text(json.dumps(report, indent=2, sort_keys=True) + "\n")
        draft.config = {
            **conf.model_dump(mode="json"),
            "skills": artifact.ref,
            "metric": sorted(metric or []),
        }
        draft.parents = [artifact.as_parent("skills")]
        draft.metrics = result.metrics
        draft.info = {"per_skill": result.per_skill, **result.notes}
    assert draft.artifact is not None
    return draft.artifact


def _clips(folder: Path, result: Evaluation, steps: int) -> None:
    """Locomotion: a rendered GIF of each skill's first closed-loop episode (every 4th step)."""
    from didi_cli.envs import locomotion_name
    from didi_cli.report.video import replay_frames, write_gif

    env = result.notes.get("env")
    if not steps or not result.rollouts or env is None or locomotion_name(env) is None:
        return
    for i, r in enumerate(result.rollouts):
        frames = replay_frames(env, r.observations[0, : min(steps, r.lengths[0]) + 1], every=4)
        if frames:
            write_gif(folder / f"skill-{i}.gif", frames, fps=12.5)


def _compare(
    st: Store,
    artifacts: list[Artifact],
    conf: EvalConfig,
    metric: list[str] | None,
    json_: bool,
) -> None:
    """Evaluates each artifact (publishing each evaluation), then one table over them all:
    a row per (dataset, method), mean and spread over the runs (seeds) that share it."""
    from didi_cli.eval.compare import COMPARED, compare, flat_metrics
    from didi_cli.eval.evaluate import evaluate as run
    from didi_cli.eval.metrics import FEATURE_SPACE
    from didi_cli.report.figures import comparison_figure, skills_grid

    results = []
    segments = {}  # each run's generated segments, for the grid
    for artifact in artifacts:
        result = run(st, artifact, conf, set(metric) if metric else None)
        evaluation = _publish(st, artifact, result, conf, metric)
        results.append((artifact, result.metrics, evaluation))
        env = result.notes.get("env") or artifact.manifest.info.get("env")
        segments[artifact.ref] = (result.segments, env)
    groups = compare([(a, m) for a, m, _ in results])
    name = "-".join(sorted({g.dataset for g in groups}))
    with st.draft("comparison", name) as draft:
        comparison_figure(draft.dir / "comparison.png", groups, COMPARED)
        for dataset in dict.fromkeys(g.dataset for g in groups):
            mine = [g for g in groups if g.dataset == dataset]
            skills_grid(  # the first run of each method, a row each
                draft.dir / f"skills-{dataset}.png",
                [(g.method, segments[g.runs[0]][0]) for g in mine],
                env_id=segments[mine[0].runs[0]][1],
                title=f"{dataset}: {conf.starts} states",
            )
        rows = [asdict(g) for g in groups]
        (draft.dir / "comparison.json").write_text(json.dumps(rows, indent=2) + "\n")
        draft.config = {**conf.model_dump(mode="json"), "skills": [a.ref for a in artifacts]}
        draft.parents = [e.as_parent("evaluation") for _, _, e in results]
        draft.metrics = flat_metrics(groups)
        draft.info = {"feature_space": FEATURE_SPACE.format(stride=conf.stride)}
    assert draft.artifact is not None
    figure = draft.artifact.path / "comparison.png"
    if json_:
        emit_json(
            {
                "artifact": draft.artifact.ref,
                "metrics": flat_metrics(groups),
                "groups": rows,
                "evaluations": [e.ref for _, _, e in results],
                "figure": str(figure),
            }
        )
        return
    table = Table("dataset", "method", "runs", *COMPARED, title="mean ± std over runs")
    for g in groups:
        cells = [_mean_std(g.mean.get(k), g.std.get(k), len(g.runs)) for k in COMPARED]
        table.add_row(g.dataset, g.method, str(len(g.runs)), *cells)
    stdout.print(table)
    stdout.print(f"figure: {figure}\nreport: {draft.artifact.ref}")


def _mean_std(mean: float | None, std: float | None, runs: int) -> str:
    if mean is None:
        return ""
    return f"{mean:.3g}" if runs == 1 or std is None else f"{mean:.3g} ± {std:.2g}"


def _label(info: dict[str, object]) -> str:
    parts = [f"skill {info['skill']}"]
    if "rollout_mode" in info:
        parts.append(f"{info['rollout_mode']}")
    elif "mode" in info:
        parts.append(f"{info['mode']}")
    if "success" in info:
        parts.append(f"success {info['success']}")
    if "normalized_score" in info:
        parts.append(f"score {info['normalized_score']}")
    return " | ".join(parts)
