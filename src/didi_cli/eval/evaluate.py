"""``didi evaluate``: what the skills do, measured against the data they came from."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import numpy.typing as npt
from pydantic import Field

from didi_cli.config import Config
from didi_cli.data.episodes import EvalLabels, h5_writer, read_eval_labels
from didi_cli.data.view import DatasetView, trained_on
from didi_cli.data.windows import Segments, make_segments
from didi_cli.envs.kitchen import KITCHEN_INSTALL_HINT, is_kitchen
from didi_cli.envs.locomotion import (
    INSTALL_HINT,
    TORSO_PATH,
    forward_velocity_index,
    locomotion_name,
    normalized_score,
    torso_path,
)
from didi_cli.errors import UsageError
from didi_cli.eval import metrics as M
from didi_cli.eval.closed_loop import (
    KITCHEN_NOTE,
    NOTE,
    STALL_PIXELS,
    STALL_STEPS,
    WINDOW,
    kitchen_scores,
    push_scores,
)
from didi_cli.eval.rollout import ReplanEvery, Rollouts, VectorMode, can_simulate, rollout
from didi_cli.skills import open_behaviour
from didi_cli.store import Artifact, Store

# the videos evaluate and stitch write; which "auto" picks is said in the artifact's info
VideoChoice = Annotated[
    Literal["auto", "mp4", "gif", "none"],
    Field(description="videos: mp4 (the video extra), gif, none, or auto: mp4 if it can, else gif"),
]

METRICS = ("diversity", "multimodality", "discriminability", "in_distribution", "modes", "rollouts")


class EvalConfig(Config):
    """Settings of ``didi evaluate`` (``--set`` keys)."""

    samples: int = Field(default=64, gt=1, description="start states M the plans start from")
    starts: Literal["initial", "any"] = Field(
        default="initial", description="start states: episodes' first states, or any state"
    )
    stride: int = Field(default=4, gt=0, description="every how many steps the features read")
    episodes: int = Field(default=4, ge=0, description="closed-loop episodes per skill")
    planner_episodes: int = Field(
        default=0, ge=0, description="closed-loop episodes per skill of a (slow) planner"
    )
    max_steps: int | None = Field(
        default=None, gt=0, description="closed-loop episode length (default: the env's)"
    )
    repeats: int = Field(default=20, gt=0, description="repeated draws of each diversity score")
    rollout_starts: Literal["reset", "data"] = Field(
        default="reset",
        description="closed-loop starts: the env's own reset seeded seed, seed + 1, ..., "
        "or the evaluation's data start states",
    )
    replan_every: ReplanEvery = None
    vector: VectorMode = Field(
        default="none",
        description="how the closed-loop episodes' envs step: none (a loop, fastest for "
        "Push, results/runtime.md), sync or async (Gymnasium vector envs; async: a "
        "process per episode, for envs whose step costs more than a pipe round trip)",
    )
    clip_steps: int = Field(
        default=400,
        ge=0,
        description="steps of each skill's video: its first closed-loop episodes, whole, "
        "and the first cut here if longer (0: none)",
    )
    video: VideoChoice = "auto"
    seed: int = Field(default=0, description="random seed")


@dataclass
class Evaluation:
    """What ``evaluate`` measured. ``notes`` are sentences for a reader (how a number was
    measured, why one was skipped); what code needs has its own field."""

    metrics: dict[str, float]
    per_skill: list[dict[str, Any]]
    notes: dict[str, str]
    starts: npt.NDArray[np.float32]
    segments: npt.NDArray[np.float32]  # (K, M, H, D) raw
    dataset: str  # the reference of the dataset the start states come from
    env_id: str | None  # the simulator the rollouts ran in, if any
    starts_from: str  # where the start states were drawn
    rollouts: list[Rollouts] = field(default_factory=list)
    data_segments: npt.NDArray[np.float32] | None = None


@dataclass
class Part:
    """The scores of one part of an evaluation: overall metrics, per-skill entries and notes."""

    metrics: dict[str, float] = field(default_factory=dict)
    per_skill: list[dict[str, Any]] = field(default_factory=list)
    notes: dict[str, str] = field(default_factory=dict)

    def add(self, other: Part) -> None:
        self.metrics.update(other.metrics)
        self.notes.update(other.notes)
        for mine, theirs in zip(self.per_skill, other.per_skill, strict=False):
            mine.update(theirs)


def mean_ci(name: str, values: list[float]) -> dict[str, float]:
    """``name``: the mean of repeated measurements; ``name_ci95``: its 95% interval."""
    arr = np.asarray(values)
    spread = float(1.96 * arr.std(ddof=1) / np.sqrt(len(arr))) if len(arr) > 1 else 0.0
    return {name: round(float(arr.mean()), 6), f"{name}_ci95": round(spread, 6)}


def pick_starts(
    view: DatasetView, horizon: int, starts: str, samples: int, rng: np.random.Generator
) -> tuple[npt.NDArray[np.int64], str]:
    """Row indices of ``samples`` start states ("initial" of an episode, or "any") with
    ``horizon`` steps of data after them; held-out episodes first."""
    ep = view.episodes
    long_enough = (ep.episode_ends - ep.episode_starts) >= horizon
    pools = []
    for ids in (view.val_ids, view.train_ids):
        ids = ids[long_enough[ids]]
        if starts == "initial":
            rows = ep.episode_starts[ids]
        else:
            rows = (
                np.concatenate(
                    [np.arange(ep.episode_starts[i], ep.episode_ends[i] - horizon + 1) for i in ids]
                )
                if len(ids)
                else np.zeros(0, np.int64)
            )
        pools.append(rng.permutation(rows))
    chosen = np.concatenate(pools)[:samples]
    source = (
        "held-out episodes"
        if len(pools[0]) >= samples
        else f"{min(len(pools[0]), samples)} from held-out episodes, the rest from training"
    )
    return chosen.astype(np.int64), source


def evaluate(
    store: Store, artifact: Artifact, config: EvalConfig, wanted: set[str] | None = None
) -> Evaluation:
    """Plans from held-out start states, scores the plans against the data's own
    continuations, and (with a simulator) rolls every skill out in closed loop."""
    if artifact.manifest.kind != "skills":
        raise UsageError(
            f"{artifact.ref} is a {artifact.manifest.kind}, not skills", hint="pass skills/NAME"
        )
    unknown = (wanted or set()) - set(METRICS)
    if unknown:
        raise UsageError(
            f"unknown metric {', '.join(sorted(unknown))}", hint=f"choose from {', '.join(METRICS)}"
        )
    want = wanted or set(METRICS)
    skills = open_behaviour(store, artifact)
    planner = artifact.manifest.config.get("method") == "diffuser"
    episodes = config.planner_episodes if planner else config.episodes
    view = trained_on(store, artifact)
    ep, h, k = view.episodes, skills.horizon, skills.num_skills
    rng = np.random.default_rng(config.seed)
    import torch

    torch.manual_seed(config.seed)  # a planner samples noise: the same seed, the same plans
    start_rows, start_source = pick_starts(view, h, config.starts, config.samples, rng)
    starts = ep.observations[start_rows]
    segments = np.stack([skills.plan_batch(starts, i) for i in range(k)])  # (K, M, H, D)
    windows = make_segments(ep, h)  # every real segment, shared by the parts below
    real = windows.rows[start_rows[:, None] + np.arange(h)[None, :]]  # the data's continuation
    scores = Part(
        {"skills": float(k), "samples": float(len(start_rows))},
        [{"skill": i} for i in range(k)],
        {"feature_space": M.FEATURE_SPACE.format(stride=config.stride)},
    )
    plans = Plans(segments, real, ep.observations.std(axis=0), skills.obs_dim, config, rng)
    scores.add(plans.spread(want))
    reference = np.zeros((0, h, 0))
    if "in_distribution" in want:
        reference, seg_std = _reference(view, windows, start_rows, rng)
        scores.add(plans.closeness(reference, seg_std, len(view.train_ids)))
    labels = read_eval_labels(view.artifact.file("data.h5"))
    if "modes" in want and labels is not None:
        scores.add(mode_scores(view, labels, plans.features(), k, windows, config))
    results: list[Rollouts] = []
    if "rollouts" in want and episodes > 0 and can_simulate(view.env_id):
        assert view.env_id is not None
        from_data = config.rollout_starts == "data"
        results = [
            rollout(skills, i, view.env_id, starts[:episodes] if from_data else None,
                    episodes=episodes, max_steps=config.max_steps, seed=config.seed,
                    replan_every=config.replan_every, vector=config.vector)
            for i in range(k)
        ]  # fmt: skip
        scores.add(rollout_scores(view, results, labels, config))
        executed = _executed_segments(results, h)
        if "in_distribution" in want and len(executed) and len(reference):
            # what the skills do when they act, against the data from the same states
            ratio = M.in_distribution(
                executed, real[:episodes], reference, seg_std, skills.obs_dim, config.stride
            )["in_distribution_ratio"]
            scores.metrics["rollout_in_distribution_ratio"] = round(ratio, 6)
    elif planner and config.episodes > 0:
        scores.notes["rollouts"] = "skipped for a planner; --set planner_episodes=N runs them"
    elif "rollouts" in want and episodes > 0 and locomotion_name(view.env_id) is not None:
        scores.notes["rollouts"] = f"skipped: {view.env_id} needs the mujoco extra ({INSTALL_HINT})"
    elif "rollouts" in want and episodes > 0 and is_kitchen(view.env_id):
        scores.notes["rollouts"] = (
            f"skipped: {view.env_id} needs gymnasium-robotics ({KITCHEN_INSTALL_HINT})"
        )
    return Evaluation(
        scores.metrics,
        scores.per_skill,
        scores.notes,
        starts,
        segments,
        dataset=view.artifact.ref,
        env_id=view.env_id if results else None,
        starts_from=f"{config.starts} states, {start_source}",
        rollouts=results,
        data_segments=real,
    )


@dataclass
class Plans:
    """The skills' plans from the start states (K, M, H, D) beside the data's own
    continuations from the same states (M, H, D), raw units."""

    segments: np.ndarray
    real: np.ndarray
    obs_std: np.ndarray
    obs_dim: int
    config: EvalConfig
    rng: np.random.Generator

    def features(self) -> np.ndarray:
        """(K * M, F): the displacement features of every plan, skill-major."""
        k, m = self.segments.shape[:2]
        states = self.segments[..., : self.obs_dim]
        return M.displacement_features(states, self.obs_std, self.config.stride).reshape(k * m, -1)

    def spread(self, want: set[str]) -> Part:
        """Diversity (all pairs, the data's, between the skills at a state), multimodality
        within each skill, and held-out discriminability."""
        c, rng = self.config, self.rng
        k, m = self.segments.shape[:2]
        feats = self.features()
        skill_of, start_of = np.repeat(np.arange(k), m), np.tile(np.arange(m), k)
        part = Part()
        if "diversity" in want:
            real = M.displacement_features(self.real[..., : self.obs_dim], self.obs_std, c.stride)
            part.metrics.update(
                mean_ci("diversity", [M.diversity(feats, rng) for _ in range(c.repeats)])
            )
            part.metrics.update(
                mean_ci("data_diversity", [M.diversity(real, rng) for _ in range(c.repeats)])
            )
            per_start = feats.reshape(k, m, -1)
            values = [M.skill_diversity(per_start, rng) for _ in range(c.repeats)]
            part.metrics.update(mean_ci("skill_diversity", values))
        if "multimodality" in want:
            values = [M.multimodality(feats, skill_of, rng) for _ in range(c.repeats)]
            part.metrics.update(mean_ci("multimodality", values))
        if "discriminability" in want and k > 1:
            judged = M.skill_features(self.segments[..., : self.obs_dim], self.obs_std, c.stride)
            accuracy = M.heldout_accuracy(judged.reshape(k * m, -1), skill_of, start_of)
            part.metrics["discriminability"] = round(accuracy, 6)
            part.notes["discriminability"] = (
                "fresh linear (logistic) classifiers, each fitted on the segments of half the"
                " start states and scored on the rest (both halves of five random halvings,"
                " averaged); they read " + M.SKILL_FEATURE_SPACE.format(stride=c.stride)
            )
        return part

    def closeness(self, reference: np.ndarray, seg_std: np.ndarray, train_episodes: int) -> Part:
        """Roughness, and how near the plans lie to the data against the data's own
        continuations (the in-distribution ratio and its parts)."""
        states = self.segments[..., : self.obs_dim]
        part = Part()
        part.metrics["roughness"] = round(M.roughness(states, self.obs_std), 6)
        data_states = self.real[..., : self.obs_dim]
        part.metrics["data_roughness"] = round(M.roughness(data_states, self.obs_std), 6)
        if not len(reference):
            part.notes["in_distribution"] = (
                f"skipped: each of the {train_episodes} training episodes holds an evaluated"
                " start state, so no episode is left to compare against (fewer --samples, or"
                " a dataset of more episodes, gives one)"
            )
            return part
        k, m, h = self.segments.shape[:3]
        generated = self.segments.reshape(k * m, h, -1)
        scores = M.in_distribution(
            generated, self.real, reference, seg_std, self.obs_dim, self.config.stride
        )
        part.metrics.update({key: round(v, 6) for key, v in scores.items()})
        return part


def _reference(
    view: DatasetView, seg: Segments, start_rows: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """(reference segments, per-column std) for the in-distribution scores.

    The reference is every training episode that holds none of the evaluation's start
    states, so no real continuation of them is its own neighbour.
    """
    ep = view.episodes
    start_episodes = np.searchsorted(ep.episode_starts, start_rows, side="right") - 1
    train = seg.subset(np.setdiff1d(view.train_ids, start_episodes))
    return train.gather(rng.permutation(len(train))[:20000]), seg.rows.std(axis=0)


def _executed_segments(results: list[Rollouts], horizon: int) -> np.ndarray:
    """(N, H, D): each closed-loop episode's first H steps (states and the actions taken),
    shaped like a plan; episodes that ended sooner are left out."""
    parts = [
        np.concatenate([r.observations[keep, :horizon], r.actions[keep, :horizon]], axis=-1)
        for r in results
        if (keep := r.lengths >= horizon).any()
    ]
    return np.concatenate(parts) if parts else np.zeros((0, horizon, 0))


def mode_scores(
    view: DatasetView,
    labels: EvalLabels,
    feats: np.ndarray,
    skills: int,
    seg: Segments,
    config: EvalConfig,
) -> Part:
    """Evaluation only: the scripted strategy each skill's plans follow, judged by a 5-NN
    on real segments labelled with it. ``feats``: the plans' features, skill-major."""
    ep, mode, names = view.episodes, labels.mode, labels.names
    n_modes = len(names) or int(mode.max()) + 1  # bins, one per name
    present = len(np.unique(mode))  # the strategies the data holds: coverage counts these
    if config.starts == "initial":
        idx = seg.before[:-1]  # each episode's first window
    else:
        idx = np.random.default_rng(config.seed).permutation(len(seg))[:20000]
    real = seg.gather(idx)
    real_feats = M.displacement_features(
        real[..., : ep.obs_dim], ep.observations.std(axis=0), config.stride
    )
    predicted = M.knn_predict(real_feats, mode[seg.locate(idx)[0]], feats)
    per_start = predicted.reshape(skills, -1)  # (K, M): the strategy of each plan
    part = Part()
    covered = set()
    for mine in per_start:
        counts = np.bincount(mine, minlength=n_modes)
        best = int(counts.argmax())
        purity = float(counts[best] / max(len(mine), 1))
        part.per_skill.append(
            {"mode": names[best] if names else best, "mode_purity": round(purity, 4)}
        )
        if purity >= 0.5:
            covered.add(best)
    # the same question asked at each start state: how many strategies do the K skills
    # between them follow from here (a skill may follow different ones from different states)
    distinct = [len(set(per_start[:, j].tolist())) for j in range(per_start.shape[1])]
    part.metrics = {
        "mode_coverage": round(len(covered) / present, 6),
        "mode_coverage_per_start": round(
            float(np.mean(distinct)) / min(present, len(per_start)), 6
        ),
        "mode_purity": round(float(np.mean([p["mode_purity"] for p in part.per_skill])), 6),
    }
    part.notes["modes"] = (
        "judged by a 5-NN classifier on real segments labelled with infos/mode (evaluation"
        " only); mode_coverage: strategies some skill follows from at least half the start"
        " states; mode_coverage_per_start: distinct strategies the skills follow from one"
        " start state, averaged, over min(K, strategies)"
    )
    return part


def rollout_scores(
    view: DatasetView, results: list[Rollouts], labels: EvalLabels | None, config: EvalConfig
) -> Part:
    """Closed-loop scores: returns and scores (locomotion) or success and coverage (Push),
    and, with labels, the strategy each skill's episodes follow."""
    assert view.env_id is not None
    if locomotion_name(view.env_id) is not None:
        part = locomotion_scores(view.env_id, results, config)
        if labels is not None:
            part.add(Part(per_skill=_behaviour_of_rollouts(view, labels, results)))
        return part
    std = view.episodes.observations.std(axis=0)
    n = len(results[0].lengths)
    shape = {
        "episodes": n,
        "steps": results[0].rewards.shape[1],
        "starts": f"the env's reset, seeds {config.seed}..{config.seed + n - 1}"
        if config.rollout_starts == "reset"
        else "the evaluation's start states",
    }
    if is_kitchen(view.env_id):
        metrics, kitchen = kitchen_scores(results, std)
        part = Part(metrics, kitchen)
        part.metrics["return_mean"] = round(float(np.mean([r.returns.mean() for r in results])), 6)
        part.notes["closed_loop"] = KITCHEN_NOTE.format(**shape)
        if labels is not None:
            part.add(_mode_of_rollouts(view, labels, results, config))
        return part
    metrics, per_skill = push_scores(results, std)
    for entry, r in zip(per_skill, results, strict=True):
        entry["return"] = round(float(r.returns.mean()), 4)
        entry["final_coverage"] = round(
            float(np.mean([f.get("coverage", np.nan) for f in r.final_info])), 4
        )
    part = Part(metrics, per_skill)
    if len(results) > 1 and "executed_discriminability" not in metrics:
        part.notes["executed_discriminability"] = (
            f"skipped: it needs two or more episodes per skill of at least {WINDOW} steps"
        )
    part.metrics["return_mean"] = round(float(np.mean([r.returns.mean() for r in results])), 6)
    part.notes["closed_loop"] = NOTE.format(
        **shape, pixels=STALL_PIXELS, stall=STALL_STEPS, window=WINDOW
    )
    cov = [float(f["coverage"]) for r in results for f in r.final_info if "coverage" in f]
    if cov:
        part.metrics["final_coverage_mean"] = round(float(np.mean(cov)), 6)
    if labels is not None:
        # a strategy is what the data's episodes do: as many steps as they last (their
        # median), not what a 300-step episode does once its push is done
        ends = view.episodes.episode_ends - view.episodes.episode_starts
        part.add(_mode_of_rollouts(view, labels, results, config, int(np.median(ends))))
    return part


def _mode_of_rollouts(
    view: DatasetView,
    labels: EvalLabels,
    results: list[Rollouts],
    config: EvalConfig,
    within: int | None = None,
) -> Part:
    """Evaluation only: the labelled mode each skill's closed-loop behaviour follows, judged
    as the plans are: every ``WINDOW``-step window of its episodes (those inside their first
    ``within`` steps, where given) by a 5-NN on real windows labelled with the mode at their
    start, the majority over its windows; a mode is covered by a skill that follows it in at
    least half its windows."""
    ep = view.episodes
    std = ep.observations.std(axis=0)
    seg = make_segments(ep, WINDOW)
    idx = np.random.default_rng(config.seed).permutation(len(seg))[:20000]
    real = seg.gather(idx)[..., : ep.obs_dim]
    real_feats = M.displacement_features(real, std, config.stride)
    real_mode = labels.mode[seg.locate(idx)[0]]
    n_modes = len(labels.names) or int(labels.mode.max()) + 1
    part = Part()
    covered = set()
    for r in results:
        limits = r.lengths if within is None else np.minimum(r.lengths, max(within, WINDOW))
        windows = [
            r.observations[i, t : t + WINDOW]
            for i, limit in enumerate(limits.tolist())
            for t in range(0, int(limit) - WINDOW + 1, WINDOW)
        ]
        if not windows:
            part.per_skill.append({"rollout_mode": "none", "rollout_mode_purity": 0.0})
            continue
        feats = M.displacement_features(np.stack(windows), std, config.stride)
        predicted = M.knn_predict(real_feats, real_mode, feats)
        counts = np.bincount(predicted, minlength=n_modes)
        best = int(counts.argmax())
        purity = float(counts[best] / len(predicted))
        part.per_skill.append({
            "rollout_mode": labels.names[best] if labels.names else best,
            "rollout_mode_purity": round(purity, 4),
        })  # fmt: skip
        if purity >= 0.5:
            covered.add(best)
    part.metrics["rollout_mode_coverage"] = round(len(covered) / len(np.unique(labels.mode)), 6)
    return part


def locomotion_scores(env_id: str, results: list[Rollouts], config: EvalConfig) -> Part:
    """Returns and D4RL normalised scores per skill (mean and standard error over episodes),
    and diversity of the closed-loop episodes in the torso-path space."""

    def se(v: np.ndarray) -> float:
        return float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else 0.0

    part = Part()
    for r in results:
        score = normalized_score(env_id, r.returns)
        last = r.observations[np.arange(len(r.lengths)), r.lengths]  # obs[1]: torso angle
        part.per_skill.append(
            {
                "return": round(float(r.returns.mean()), 2),
                "return_se": round(se(r.returns), 2),
                "normalized_score": round(float(score.mean()), 2),
                "normalized_score_se": round(se(score), 2),
                "episode_length": round(float(r.lengths.mean()), 1),
                # breakdowns: ended by the env (a fall), or on its back (a flipped cheetah)
                "fell": round(float(np.mean(r.lengths < r.observations.shape[1] - 1)), 3),
                "upside_down": round(float(np.mean(np.abs(last[:, 1]) > np.pi / 2)), 3),
            }
        )
    returns = np.concatenate([r.returns for r in results])
    out = part.metrics
    out["return_mean"] = round(float(returns.mean()), 4)
    out["normalized_score_mean"] = round(float(normalized_score(env_id, returns).mean()), 4)
    out["normalized_score_min_skill"] = min(p["normalized_score"] for p in part.per_skill)
    # one shared length, so every episode has the same feature: the shortest episode's
    steps = int(min(r.observations.shape[1] for r in results))
    every = max(1, (steps - 1) // 20)
    paths = [torso_path(env_id, r.observations[:, :steps], r.lengths)[:, ::every] for r in results]
    feats = np.concatenate([p.reshape(len(p), -1) for p in paths])
    skill_of = np.concatenate([np.full(len(p), i) for i, p in enumerate(paths)])
    rng = np.random.default_rng(config.seed)
    if len(feats) > 1:
        out.update(
            mean_ci("rollout_diversity", [M.diversity(feats, rng) for _ in range(config.repeats)])
        )
        if min(len(p) for p in paths) > 1:
            values = [M.multimodality(feats, skill_of, rng) for _ in range(config.repeats)]
            out.update(mean_ci("rollout_multimodality", values))
    for info, path in zip(part.per_skill, paths, strict=True):
        info["distance"] = round(float(path[:, -1, 0].mean()), 2)
    part.notes["rollout_feature_space"] = TORSO_PATH.format(every=every)
    return part


def _behaviour_of_rollouts(
    view: DatasetView, labels: EvalLabels, results: list[Rollouts]
) -> list[dict[str, Any]]:
    """Evaluation only: the labelled behaviour whose mean forward velocity is nearest each
    skill's closed-loop episodes' (the built-in mixtures' behaviours differ by speed)."""
    assert view.env_id is not None
    index = forward_velocity_index(view.env_id)
    ep = view.episodes
    modes = np.unique(labels.mode)
    speeds = np.array([ep.observations[labels.mode == j, index].mean() for j in modes])
    out = []
    for r in results:
        moving = np.arange(r.observations.shape[1] - 1)[None, :] < r.lengths[:, None]
        speed = float(r.observations[:, :-1, index][moving].mean())
        best = int(modes[np.argmin(np.abs(speeds - speed))])
        out.append({"rollout_mode": labels.names[best] if labels.names else best,
                    "speed": round(speed, 3)})  # fmt: skip
    return out


def export(
    path: Path, evaluation: Evaluation, skills_ref: str, dataset_ref: str, obs_dim: int
) -> None:
    """Writes the contract's layout: observations (K, M, H, obs_dim), actions (K, M, H, act_dim)."""
    seg = evaluation.segments
    tmp = path.with_name(path.name + ".part")
    try:
        _write_export(tmp, evaluation, skills_ref, dataset_ref, obs_dim, seg)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    tmp.replace(path)


def _write_export(
    tmp: Path,
    evaluation: Evaluation,
    skills_ref: str,
    dataset_ref: str,
    obs_dim: int,
    seg: np.ndarray,
) -> None:
    with h5_writer(tmp) as f:
        f.create_dataset("observations", data=seg[..., :obs_dim])
        f.create_dataset("actions", data=seg[..., obs_dim:])
        f.create_dataset("start_states", data=evaluation.starts)
        f.attrs.update(
            {
                "skill_encoding": "one-hot",
                "skills": skills_ref,
                "dataset": dataset_ref,
                "units": "raw",
                "starts": evaluation.starts_from,
            }
        )
        if evaluation.rollouts:
            g = f.create_group("rollouts")
            for i, r in enumerate(evaluation.rollouts):
                s = g.create_group(f"skill_{i}")
                for key in ("observations", "actions", "rewards", "lengths", "success"):
                    s.create_dataset(key, data=getattr(r, key))
