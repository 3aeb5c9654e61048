"""The artifacts that measure skills: each function runs its measurement and publishes
it (figures, a JSON report, the metrics in the manifest), so Python users get the same
artifacts as the command line.

    evaluation/NAME     publish_evaluation     (didi evaluate SKILLS)
    comparison/NAMES    publish_comparison     (didi evaluate SKILLS SKILLS ...)
    stitch/NAME         publish_stitch         (didi stitch)
    interpolation/NAME  publish_interpolation  (didi interpolate)
    finetune/NAME       publish_finetune       (didi finetune)
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from didi_cli.envs import push_shape
from didi_cli.eval.compare import COMPARED, Group, compare, flat_metrics
from didi_cli.eval.evaluate import EvalConfig, Evaluation, evaluate, export
from didi_cli.eval.interpolate import InterpolateConfig, InterpolateResult, interpolate
from didi_cli.eval.metrics import FEATURE_SPACE
from didi_cli.eval.rollout import Rollouts
from didi_cli.eval.stitch import StitchConfig, StitchResult, stitch
from didi_cli.finetune.run import FinetuneRun, run_finetune
from didi_cli.finetune.search import FinetuneConfig
from didi_cli.models.weights import save_torch
from didi_cli.report.figures import (
    closed_loop_figure,
    comparison_figure,
    interpolation_figure,
    skills_figure,
    skills_grid,
    stitch_figure,
)
from didi_cli.report.video import Format, replay, video_format, write_video
from didi_cli.skills.load import record_of
from didi_cli.store import Artifact, Store


def _write_json(path: Path, data: Any, indent: int = 2) -> None:
    path.write_text(json.dumps(data, indent=indent, sort_keys=True) + "\n")


# ---- evaluation and comparison ------------------------------------------------------------
def publish_evaluation(
    store: Store,
    skills: Artifact,
    config: EvalConfig,
    metrics: set[str] | None = None,
    *,
    export_to: Path | None = None,
) -> tuple[Artifact, Evaluation]:
    """Evaluates ``skills`` and publishes evaluation/NAME (``export_to``: also the
    contract's HDF5 of the generated behaviour)."""
    fmt = video_format(config.video)  # an mp4 that cannot be written stops here, before work
    result = evaluate(store, skills, config, metrics)
    if export_to is not None:
        export(export_to, result, skills.ref, result.dataset, record_of(skills).obs_dim)
    with store.draft("evaluation", skills.manifest.name) as draft:
        skills_figure(
            draft.dir / "skills.png",
            result.segments,
            env_id=result.env_id or skills.manifest.info.get("env"),
            rollouts=result.rollouts or None,
            labels=[_label(p) for p in result.per_skill],
            title=f"{skills.ref}: {result.starts_from}",
        )
        shape = push_shape(result.env_id)
        if result.rollouts and shape is not None:
            closed_loop_figure(
                draft.dir / "closed_loop.png",
                result.rollouts,
                shape,
                labels=[_label(p) for p in result.per_skill],
                title=f"{skills.ref} in closed loop ({result.env_id})",
            )
        _clips(draft.dir, result, config.clip_steps, fmt)
        context = context_of(result)
        report = {
            "metrics": result.metrics,
            "per_skill": result.per_skill,
            "notes": result.notes,
            **context,
        }
        _write_json(draft.dir / "report.json", report)
        draft.config = {
            **config.model_dump(mode="json"),
            "skills": skills.ref,
            "metric": sorted(metrics or []),
        }
        draft.parents = [skills.as_parent("skills")]
        draft.metrics = result.metrics
        draft.info = {"per_skill": result.per_skill, **context, **result.notes}
    assert draft.artifact is not None
    return draft.artifact, result


def context_of(result: Evaluation) -> dict[str, str | None]:
    """Where an evaluation's numbers come from: its dataset, simulator and start states."""
    return {"dataset": result.dataset, "env": result.env_id, "starts": result.starts_from}


@dataclass(frozen=True)
class Comparison:
    artifact: Artifact
    groups: list[Group]
    evaluations: list[Artifact]


def publish_comparison(
    store: Store, runs: list[Artifact], config: EvalConfig, metrics: set[str] | None = None
) -> Comparison:
    """Evaluates each skills artifact (publishing each evaluation), then publishes one
    comparison: a row per (dataset, method), mean and spread over the runs that share it."""
    video_format(config.video)  # before the first run: an mp4 that cannot be written stops here
    evaluations, results = [], []
    segments: dict[str, tuple[np.ndarray, str | None]] = {}  # each run's plans, for the grid
    for skills in runs:
        evaluation, result = publish_evaluation(store, skills, config, metrics)
        evaluations.append(evaluation)
        results.append((skills, result.metrics))
        segments[skills.ref] = (result.segments, result.env_id or skills.manifest.info.get("env"))
    groups = compare(results)
    name = "-".join(sorted({g.dataset for g in groups}))
    with store.draft("comparison", name) as draft:
        comparison_figure(draft.dir / "comparison.png", groups, COMPARED)
        for dataset in dict.fromkeys(g.dataset for g in groups):
            mine = [g for g in groups if g.dataset == dataset]
            skills_grid(  # the first run of each method, a row each
                draft.dir / f"skills-{dataset}.png",
                [(g.method, segments[g.runs[0]][0]) for g in mine],
                env_id=segments[mine[0].runs[0]][1],
                title=f"{dataset}: {config.starts} states",
            )
        _write_json(draft.dir / "comparison.json", [asdict(g) for g in groups])
        draft.config = {**config.model_dump(mode="json"), "skills": [a.ref for a in runs]}
        draft.parents = [e.as_parent("evaluation") for e in evaluations]
        draft.metrics = flat_metrics(groups)
        draft.info = {"feature_space": FEATURE_SPACE.format(stride=config.stride)}
    assert draft.artifact is not None
    return Comparison(draft.artifact, groups, evaluations)


def _clips(folder: Path, result: Evaluation, steps: int, fmt: Format | None) -> None:
    """Each skill's first closed-loop episodes as a video, skill-{i}.mp4 (or .gif), named
    in the notes."""
    env = result.env_id
    if fmt is None or not steps or not result.rollouts or env is None:
        return
    names, fps = [], 0.0
    for i, r in enumerate(result.rollouts):
        skill = int(result.per_skill[i].get("skill", i))
        episodes = _first_episodes(r, steps)
        video = replay(env, episodes, [skill] * len(episodes))
        if video is None:  # an env that cannot be replayed
            return
        names.append(write_video(folder / f"skill-{i}", video, fmt).name)
        fps = video.fps
    result.notes["videos"] = (
        f"{', '.join(names)}: each skill's first closed-loop episodes (up to {steps} steps) "
        f"in real time, {fps:g} frames a second, framed in the skill's colour"
    )


def _first_episodes(r: Rollouts, steps: int) -> list[np.ndarray]:
    """The states of whole episodes, in order, while they fit in ``steps`` steps; at least
    the first, cut at ``steps``."""
    episodes: list[np.ndarray] = []
    used = 0
    for observations, length in zip(r.observations, r.lengths, strict=True):
        if episodes and used + length > steps:
            break
        shown = min(int(length), steps)
        episodes.append(observations[: shown + 1])
        used += shown
    return episodes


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


# ---- stitching and interpolation ----------------------------------------------------------
def publish_stitch(
    store: Store, skills: Artifact, schedule: str, config: StitchConfig
) -> tuple[Artifact, StitchResult]:
    """Runs the schedule (SKILL:STEPS,...) and publishes stitch/NAME (figure, video, report)."""
    fmt = video_format(config.video)  # an mp4 that cannot be written stops here, before work
    result = stitch(store, skills, schedule, config)
    run = result.rollouts
    observations = [run.observations[e, : run.lengths[e] + 1] for e in range(len(run.lengths))]
    order = [s.skill for s in result.schedule]
    labels = [
        f"episode {ep['episode']}: "
        + " ".join("ok" if s.get("matched") else "x" for s in ep["stretches"])
        + (" | breakdown" if ep["breakdown"] else "")
        for ep in result.episodes
    ]
    with store.draft("stitch", skills.manifest.name) as draft:
        stitch_figure(
            draft.dir / "stitch.png",
            observations,
            result.bounds,
            order,
            env_id=result.env_id,
            labels=labels,
            title=f"{skills.ref}: schedule {schedule}",
        )
        if fmt is not None:
            _stitch_video(draft.dir, result, observations[0], fmt)
        report = {"metrics": result.metrics, "episodes": result.episodes, "notes": result.notes}
        _write_json(draft.dir / "report.json", report)
        draft.config = {
            **config.model_dump(mode="json"),
            "skills": skills.ref,
            "schedule": schedule,
        }
        draft.parents = [skills.as_parent("skills")]
        draft.metrics = result.metrics
        draft.info = dict(result.notes)
    assert draft.artifact is not None
    return draft.artifact, result


def _stitch_video(folder: Path, result: StitchResult, states: np.ndarray, fmt: Format) -> None:
    """The first stitched episode as stitch.mp4 (or .gif), named in the notes."""
    in_control = [s.skill for s in result.schedule for _ in range(s.steps)]
    video = replay(result.env_id, [states], [in_control])
    if video is None:  # an env that cannot be replayed
        return
    name = write_video(folder / "stitch", video, fmt).name
    result.notes["video"] = (
        f"{name}: episode 0 in real time, {video.fps:g} frames a second, framed in the colour "
        "of the skill in control"
    )


def publish_interpolation(
    store: Store, skills: Artifact, start: int, end: int, steps: int, config: InterpolateConfig
) -> tuple[Artifact, InterpolateResult]:
    """Blends skill ``start`` into ``end`` in ``steps`` values of alpha and publishes
    interpolation/NAME (figure, report)."""
    result = interpolate(store, skills, start, end, steps, config)
    with store.draft("interpolation", skills.manifest.name) as draft:
        interpolation_figure(
            draft.dir / "interpolation.png",
            result.alphas,
            result.progress,
            result.rollouts,
            env_id=result.env_id,
            title=f"{skills.ref}: skill {start} -> {end}, "
            f"rank correlation {result.metrics.get('rank_correlation', float('nan')):.2f}",
        )
        report = {
            "metrics": result.metrics,
            "alphas": result.alphas.tolist(),
            "progress": result.progress.round(6).tolist(),
            "notes": result.notes,
        }
        _write_json(draft.dir / "report.json", report)
        draft.config = {
            **config.model_dump(mode="json"),
            "skills": skills.ref,
            "from": start,
            "to": end,
            "steps": steps,
        }
        draft.parents = [skills.as_parent("skills")]
        draft.metrics = result.metrics
        draft.info = dict(result.notes)
    assert draft.artifact is not None
    return draft.artifact, result


# ---- fine-tuning --------------------------------------------------------------------------
def publish_finetune(
    store: Store,
    skills: Artifact,
    task: str,
    config: FinetuneConfig,
    *,
    tasks: int = 50,
    task_seed: int = 0,
) -> tuple[Artifact, FinetuneRun]:
    """Fine-tunes on the task suite and publishes finetune/NAME: per-task results, and the
    tuned z schedules (z.npy) or the tuned policy (policy.pt)."""
    run = run_finetune(store, skills, task, config, tasks=tasks, task_seed=task_seed)
    with store.draft("finetune", run.name) as draft:
        _write_json(draft.dir / "results.json", run.per_task, indent=1)
        tuned = run.tuned
        if tuned.z is not None:
            np.save(draft.dir / "z.npy", tuned.z)
        elif tuned.weights is not None and len(tuned.weights) == 1 and tuned.weights[0]:
            save_torch(tuned.weights[0], draft.dir / "policy.pt")
        draft.config = {
            **config.model_dump(mode="json"),
            "skills": skills.ref,
            "task": task,
            "task_seed": task_seed,
            "tasks": tasks,
        }
        draft.parents = [skills.as_parent("skills")]
        draft.metrics = run.metrics
        draft.info = {"env": skills.manifest.info.get("env")}
    assert draft.artifact is not None
    return draft.artifact, run
