"""``didi evaluate``: what the skills do, measured against the data they came from."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from pydantic import Field

from didi_cli.config import Config
from didi_cli.data.episodes import h5_writer, read_eval_labels
from didi_cli.data.view import DatasetView, trained_on
from didi_cli.data.windows import Segments, make_segments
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
from didi_cli.eval.rollout import Rollouts, can_simulate, rollout
from didi_cli.skills import Behaviour, open_behaviour
from didi_cli.store import Artifact, Store

METRICS = ("diversity", "multimodality", "discriminability", "in_distribution", "modes", "rollouts")


class EvalConfig(Config):
    samples: int = Field(default=64, gt=1)
    starts: Literal["initial", "any"] = "initial"
    stride: int = Field(default=4, gt=0)
    episodes: int = Field(default=4, ge=0)
    # a planner (method=diffuser) takes seconds per action: no rollouts unless asked
    planner_episodes: int = Field(default=0, ge=0)
    max_steps: int | None = Field(default=None, gt=0)
    repeats: int = Field(default=20, gt=0)
    replan_every: int = Field(default=1, gt=0)  # actions executed per plan (1: the first only)
    clip_steps: int = Field(default=400, ge=0)  # locomotion: a GIF of each skill's first episode
    seed: int = 0


@dataclass
class Evaluation:
    metrics: dict[str, float]
    per_skill: list[dict[str, Any]]
    notes: dict[str, Any]
    starts: npt.NDArray[np.float32]
    segments: npt.NDArray[np.float32]  # (K, M, H, D) raw
    rollouts: list[Rollouts] = field(default_factory=list)
    data_segments: npt.NDArray[np.float32] | None = None


def _with_ci(name: str, values: list[float], out: dict[str, float]) -> None:
    arr = np.asarray(values)
    out[name] = round(float(arr.mean()), 6)
    out[f"{name}_ci95"] = round(
        float(1.96 * arr.std(ddof=1) / np.sqrt(len(arr))) if len(arr) > 1 else 0.0, 6
    )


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
    dataset = view.artifact
    ep, h, k = view.episodes, skills.horizon, skills.num_skills
    rng = np.random.default_rng(config.seed)
    import torch

    torch.manual_seed(config.seed)  # a planner samples noise: the same seed, the same plans
    start_rows, start_source = pick_starts(view, h, config.starts, config.samples, rng)
    starts = ep.observations[start_rows]
    m = len(start_rows)
    segments = np.stack([skills.plan_batch(starts, i) for i in range(k)])  # (K, M, H, D)
    obs_std = ep.observations.std(axis=0)
    windows = make_segments(ep, h)  # every real segment, shared by the metrics below
    real = windows.rows[start_rows[:, None] + np.arange(h)[None, :]]  # the data's continuation
    feats = M.displacement_features(
        segments[..., : skills.obs_dim], obs_std, config.stride
    ).reshape(k * m, -1)
    real_feats = M.displacement_features(real[..., : skills.obs_dim], obs_std, config.stride)
    skill_of = np.repeat(np.arange(k), m)
    start_of = np.tile(np.arange(m), k)
    out: dict[str, float] = {"skills": float(k), "samples": float(m)}
    notes: dict[str, Any] = {
        "feature_space": M.FEATURE_SPACE.format(stride=config.stride),
        "starts": f"{config.starts} states, {start_source}",
        "dataset": dataset.ref,
    }
    if "diversity" in want:
        _with_ci("diversity", [M.diversity(feats, rng) for _ in range(config.repeats)], out)
        _with_ci(
            "data_diversity", [M.diversity(real_feats, rng) for _ in range(config.repeats)], out
        )
        per_start = feats.reshape(k, m, -1)
        values = [M.skill_diversity(per_start, rng) for _ in range(config.repeats)]
        _with_ci("skill_diversity", values, out)
    if "multimodality" in want:
        _with_ci(
            "multimodality",
            [M.multimodality(feats, skill_of, rng) for _ in range(config.repeats)],
            out,
        )
    if "discriminability" in want and k > 1:
        judged = M.skill_features(segments[..., : skills.obs_dim], obs_std, config.stride)
        accuracy = M.heldout_accuracy(judged.reshape(k * m, -1), skill_of, start_of)
        out["discriminability"] = round(accuracy, 6)
        notes["discriminability"] = (
            "fresh linear (logistic) classifiers, each fitted on the segments of half the"
            " start states and scored on the rest (both halves of five random halvings,"
            " averaged); they read " + M.SKILL_FEATURE_SPACE.format(stride=config.stride)
        )
    reference = np.zeros((0, h, 0))
    if "in_distribution" in want:
        out["roughness"] = round(M.roughness(segments[..., : skills.obs_dim], obs_std), 6)
        out["data_roughness"] = round(M.roughness(real[..., : skills.obs_dim], obs_std), 6)
        # both sides start from the same states: the plans and the data's own continuations
        reference, seg_std = _reference(view, windows, start_rows, rng)
        if len(reference):
            generated = segments.reshape(k * m, h, -1)
            scores = M.in_distribution(
                generated, real, reference, seg_std, skills.obs_dim, config.stride
            )
            out.update({key: round(v, 6) for key, v in scores.items()})
        else:
            notes["in_distribution"] = (
                f"skipped: each of the {len(view.train_ids)} training episodes holds an"
                " evaluated start state, so no episode is left to compare against (fewer"
                " --samples, or a dataset of more episodes, gives one)"
            )
    per_skill: list[dict[str, Any]] = [{"skill": i} for i in range(k)]
    labels = read_eval_labels(dataset.file("data.h5"))
    if "modes" in want and labels is not None:
        _modes(
            view,
            labels.mode,
            labels.names,
            feats,
            skill_of,
            windows,
            config,
            obs_std,
            out,
            per_skill,
            notes,
        )
    results: list[Rollouts] = []
    if "rollouts" in want and episodes > 0 and can_simulate(view.env_id):
        assert view.env_id is not None
        results = _rollouts(skills, view, starts[:episodes], config, labels, out, per_skill, notes)
        notes["env"] = view.env_id
        executed = _executed_segments(results, h)
        if "in_distribution" in want and len(executed) and len(reference):
            # what the skills do when they act, against the data from the same states
            scores = M.in_distribution(
                executed, real[:episodes], reference, seg_std, skills.obs_dim, config.stride
            )
            out["rollout_in_distribution_ratio"] = round(scores["in_distribution_ratio"], 6)
    elif planner and config.episodes > 0:
        notes["rollouts"] = "skipped for a planner; --set planner_episodes=N runs them"
    elif "rollouts" in want and episodes > 0 and locomotion_name(view.env_id) is not None:
        notes["rollouts"] = f"skipped: {view.env_id} needs the mujoco extra ({INSTALL_HINT})"
    return Evaluation(out, per_skill, notes, starts, segments, results, real)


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
    return train.gather(rng.permutation(len(train.starts))[:20000]), seg.rows.std(axis=0)


def _executed_segments(results: list[Rollouts], horizon: int) -> np.ndarray:
    """(N, H, D): each closed-loop episode's first H steps (states and the actions taken),
    shaped like a plan; episodes that ended sooner are left out."""
    parts = [
        np.concatenate([r.observations[keep, :horizon], r.actions[keep, :horizon]], axis=-1)
        for r in results
        if (keep := r.lengths >= horizon).any()
    ]
    return np.concatenate(parts) if parts else np.zeros((0, horizon, 0))


def _modes(
    view: DatasetView,
    mode: np.ndarray,
    names: tuple[str, ...],
    feats: np.ndarray,
    skill_of: np.ndarray,
    seg: Segments,
    config: EvalConfig,
    obs_std: np.ndarray,
    out: dict[str, float],
    per_skill: list[dict[str, Any]],
    notes: dict[str, Any],
) -> None:
    """Evaluation only: the scripted strategy each skill's segments follow (k-NN on real ones)."""
    ep = view.episodes
    if config.starts == "initial":
        first = np.isin(seg.starts, ep.episode_starts)
        idx = np.flatnonzero(first)
    else:
        idx = np.random.default_rng(config.seed).permutation(len(seg.starts))[:20000]
    real = seg.gather(idx)
    real_feats = M.displacement_features(real[..., : ep.obs_dim], obs_std, config.stride)
    predicted = M.knn_predict(real_feats, mode[seg.starts[idx]], feats)
    covered = set()
    for i, info in enumerate(per_skill):
        mine = predicted[skill_of == i]
        counts = np.bincount(mine, minlength=len(names) or int(mode.max()) + 1)
        best = int(counts.argmax())
        purity = float(counts[best] / max(len(mine), 1))
        info.update({"mode": names[best] if names else best, "mode_purity": round(purity, 4)})
        if purity >= 0.5:
            covered.add(best)
    n_modes = len(names) or int(mode.max()) + 1
    out["mode_coverage"] = round(len(covered) / n_modes, 6)
    # the same question asked at each start state: how many strategies do the K skills
    # between them follow from here (a skill may follow different ones from different states)
    per_start = predicted.reshape(len(per_skill), -1)
    distinct = [len(set(per_start[:, j].tolist())) for j in range(per_start.shape[1])]
    out["mode_coverage_per_start"] = round(
        float(np.mean(distinct)) / min(n_modes, len(per_skill)), 6
    )
    out["mode_purity"] = round(float(np.mean([p["mode_purity"] for p in per_skill])), 6)
    notes["modes"] = (
        "judged by a 5-NN classifier on real segments labelled with infos/mode (evaluation"
        " only); mode_coverage: strategies some skill follows from at least half the start"
        " states; mode_coverage_per_start: distinct strategies the skills follow from one"
        " start state, averaged, over min(K, strategies)"
    )


def _rollouts(
    skills: Behaviour,
    view: DatasetView,
    starts: np.ndarray,
    config: EvalConfig,
    labels: Any,
    out: dict[str, float],
    per_skill: list[dict[str, Any]],
    notes: dict[str, Any],
) -> list[Rollouts]:
    assert view.env_id is not None
    results = []
    for i in range(len(per_skill)):
        r = rollout(
            skills,
            i,
            view.env_id,
            starts,
            max_steps=config.max_steps,
            seed=config.seed,
            replan_every=config.replan_every,
        )
        results.append(r)
    if locomotion_name(view.env_id) is not None:
        _locomotion(view.env_id, results, config, out, per_skill, notes)
        if labels is not None:
            _behaviour_of_rollouts(view, labels, results, per_skill)
        return results
    for info, r in zip(per_skill, results, strict=True):
        info.update(
            {
                "success": round(float(r.success.mean()), 4),
                "return": round(float(r.returns.mean()), 4),
                "final_coverage": round(
                    float(np.mean([f.get("coverage", np.nan) for f in r.final_info])), 4
                ),
            }
        )
    out["success_rate"] = round(float(np.mean([r.success.mean() for r in results])), 6)
    out["return_mean"] = round(float(np.mean([r.returns.mean() for r in results])), 6)
    cov = [float(f["coverage"]) for r in results for f in r.final_info if "coverage" in f]
    if cov:
        out["final_coverage_mean"] = round(float(np.mean(cov)), 6)
    if (
        labels is not None
    ):  # closed-loop strategy: nearest mode centroid of the episode's net displacement
        ep = view.episodes
        disp = ep.observations[ep.episode_ends - 1] - ep.observations[ep.episode_starts]
        ep_mode = labels.mode[ep.episode_starts]
        scale = ep.observations.std(axis=0) + 1e-8
        centroids = np.stack([disp[ep_mode == j].mean(0) for j in np.unique(ep_mode)]) / scale
        covered = set()
        for i, r in enumerate(results):
            final = r.observations[np.arange(len(r.lengths)), r.lengths] - r.observations[:, 0]
            assigned = np.argmin(
                (((final / scale)[:, None, :] - centroids[None]) ** 2).sum(-1), axis=1
            )
            counts = np.bincount(assigned, minlength=len(centroids))
            best = int(counts.argmax())
            purity = counts[best] / len(assigned)
            per_skill[i]["rollout_mode"] = labels.names[best] if labels.names else best
            per_skill[i]["rollout_mode_purity"] = round(float(purity), 4)
            if purity >= 0.5:
                covered.add(best)
        out["rollout_mode_coverage"] = round(len(covered) / len(centroids), 6)
    return results


def _locomotion(
    env_id: str,
    results: list[Rollouts],
    config: EvalConfig,
    out: dict[str, float],
    per_skill: list[dict[str, Any]],
    notes: dict[str, Any],
) -> None:
    """Returns and D4RL normalised scores per skill (mean and standard error over episodes),
    and diversity of the closed-loop episodes in the torso-path space."""

    def se(v: np.ndarray) -> float:
        return float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else 0.0

    for info, r in zip(per_skill, results, strict=True):
        score = normalized_score(env_id, r.returns)
        last = r.observations[np.arange(len(r.lengths)), r.lengths]  # obs[1]: torso angle
        info.update(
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
    out["return_mean"] = round(float(returns.mean()), 4)
    out["normalized_score_mean"] = round(float(normalized_score(env_id, returns).mean()), 4)
    out["normalized_score_min_skill"] = min(p["normalized_score"] for p in per_skill)
    # one shared length, so every episode has the same feature: the shortest episode's
    steps = int(min(r.observations.shape[1] for r in results))
    every = max(1, (steps - 1) // 20)
    paths = [torso_path(env_id, r.observations[:, :steps], r.lengths)[:, ::every] for r in results]
    feats = np.concatenate([p.reshape(len(p), -1) for p in paths])
    skill_of = np.concatenate([np.full(len(p), i) for i, p in enumerate(paths)])
    rng = np.random.default_rng(config.seed)
    if len(feats) > 1:
        _with_ci("rollout_diversity", [M.diversity(feats, rng) for _ in range(config.repeats)], out)
        if min(len(p) for p in paths) > 1:
            values = [M.multimodality(feats, skill_of, rng) for _ in range(config.repeats)]
            _with_ci("rollout_multimodality", values, out)
    final_x = [float(p[:, -1, 0].mean()) for p in paths]
    for info, x in zip(per_skill, final_x, strict=True):
        info["distance"] = round(x, 2)
    notes["rollout_feature_space"] = TORSO_PATH.format(every=every)


def _behaviour_of_rollouts(
    view: DatasetView, labels: Any, results: list[Rollouts], per_skill: list[dict[str, Any]]
) -> None:
    """Evaluation only: the labelled behaviour whose mean forward velocity is nearest each
    skill's closed-loop episodes' (the built-in mixtures' behaviours differ by speed)."""
    assert view.env_id is not None
    index = forward_velocity_index(view.env_id)
    ep = view.episodes
    modes = np.unique(labels.mode)
    speeds = np.array([ep.observations[labels.mode == j, index].mean() for j in modes])
    for info, r in zip(per_skill, results, strict=True):
        moving = np.arange(r.observations.shape[1] - 1)[None, :] < r.lengths[:, None]
        speed = float(r.observations[:, :-1, index][moving].mean())
        best = int(modes[np.argmin(np.abs(speeds - speed))])
        info["rollout_mode"] = labels.names[best] if labels.names else best
        info["speed"] = round(speed, 3)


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
                "starts": evaluation.notes["starts"],
            }
        )
        if evaluation.rollouts:
            g = f.create_group("rollouts")
            for i, r in enumerate(evaluation.rollouts):
                s = g.create_group(f"skill_{i}")
                for key in ("observations", "actions", "rewards", "lengths", "success"):
                    s.create_dataset(key, data=getattr(r, key))
