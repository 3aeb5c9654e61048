"""``didi stitch``: one closed-loop episode that switches skills on a schedule.

Each stretch of the schedule is judged against the skill's stand-alone behaviour: every
skill first runs alone, closed loop, from reference start states; windows of its executed
states (in the features of the evaluation's skill classifier) train a fresh linear
classifier (``metrics.SkillClassifier``), which then names the skill each stretch of the
stitched episode looks like. A stretch matches when the majority of its windows are
classified as the scheduled skill.

Breakdowns: an episode that terminates without success (a fall, for locomotion), states
that stop being finite, or the agent stuck: over ``stuck_steps`` steps the state moves
less than ``stuck_fraction`` of what the stand-alone skills move over as many steps.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from pydantic import Field

from didi_cli.config import Config
from didi_cli.data.view import trained_on
from didi_cli.errors import UsageError
from didi_cli.eval import metrics as M
from didi_cli.eval.evaluate import VideoChoice, pick_starts
from didi_cli.eval.rollout import ReplanEvery, Rollouts, episode_limit, require_simulator, rollout
from didi_cli.skills import Behaviour, open_behaviour
from didi_cli.store import Artifact, Store


class StitchConfig(Config):
    """Settings of ``didi stitch`` (``--set`` keys)."""

    episodes: int = Field(default=16, gt=0, description="stitched episodes, one per start state")
    reference_episodes: int = Field(
        default=16, gt=1, description="stand-alone episodes per skill the stretches are judged by"
    )
    starts: Literal["initial", "any"] = Field(
        default="initial", description="start states: episodes' first states, or any state"
    )
    stride: int = Field(default=4, gt=0, description="every how many steps the features read")
    stuck_steps: int = Field(
        default=20, gt=1, description="steps of too little motion that count as a breakdown"
    )
    stuck_fraction: float = Field(
        default=0.05, ge=0.0, description="too little: this share of the data's typical motion"
    )
    replan_every: ReplanEvery = None
    video: VideoChoice = "auto"
    seed: int = Field(default=0, description="random seed")


@dataclass(frozen=True)
class Stretch:
    skill: int
    steps: int


def parse_schedule(text: str, num_skills: int) -> list[Stretch]:
    """``"0:40,3:40,0:40"`` -> stretches; skills must be in [0, K), steps positive."""
    stretches = []
    for part in text.split(","):
        skill, sep, steps = part.strip().partition(":")
        if not sep or not skill.strip().isdigit() or not steps.strip().isdigit():
            raise UsageError(
                f"--schedule: '{part.strip()}' is not SKILL:STEPS",
                hint="write it as 0:40,3:40,0:40",
            )
        s, n = int(skill), int(steps)
        if s >= num_skills:
            raise UsageError(
                f"--schedule: skill {s} is out of range", hint=f"use 0..{num_skills - 1}"
            )
        if n <= 0:
            raise UsageError(f"--schedule: {part.strip()} has no steps", hint="use STEPS >= 1")
        stretches.append(Stretch(s, n))
    return stretches


@dataclass
class StitchResult:
    metrics: dict[str, float]
    episodes: list[dict[str, Any]]
    notes: dict[str, Any]
    schedule: list[Stretch]
    rollouts: Rollouts
    env_id: str
    window: int
    bounds: list[int] = field(default_factory=list)  # step at which each stretch starts


def stitch(store: Store, artifact: Artifact, text: str, config: StitchConfig) -> StitchResult:
    """``text``: the schedule, as ``parse_schedule`` reads it."""
    behaviour = open_behaviour(store, artifact)
    schedule = parse_schedule(text, behaviour.num_skills)
    view = trained_on(store, artifact)
    env_id = require_simulator(view.env_id, view.artifact.ref, "stitching runs closed loop")
    total = sum(s.steps for s in schedule)
    limit = episode_limit(env_id)
    if total > limit:
        raise UsageError(
            f"--schedule is {total} steps; {env_id} episodes end at {limit}",
            hint="shorten the stretches",
        )
    window = min(min(s.steps for s in schedule), behaviour.horizon)
    if window < 2 * config.stride:
        raise UsageError(
            f"the shortest stretch ({window} steps) is too short to recognise a skill",
            hint=f"give every stretch at least {2 * config.stride} steps",
        )
    rng = np.random.default_rng(config.seed)
    std = view.episodes.observations.std(axis=0)
    ref_rows, _ = pick_starts(view, 1, "any", config.reference_episodes, rng)
    ref_starts = view.episodes.observations[ref_rows]
    longest = max(s.steps for s in schedule)
    reference = _Reference.build(behaviour, env_id, ref_starts, longest, window, std, config)
    rows, source = pick_starts(view, 1, config.starts, config.episodes, rng)
    bounds = np.concatenate([[0], np.cumsum([s.steps for s in schedule])]).astype(int)
    skills = np.repeat([s.skill for s in schedule], [s.steps for s in schedule])

    def skill_at(t: int) -> int:
        return int(skills[min(t, len(skills) - 1)])

    starts = view.episodes.observations[rows]
    run = rollout(
        behaviour, skill_at, env_id, starts, max_steps=total, seed=config.seed,
        replan_every=config.replan_every,
    )  # fmt: skip
    episodes = [
        _judge(run, e, schedule, bounds, reference, config) for e in range(len(run.lengths))
    ]
    reached = [s for ep in episodes for s in ep["stretches"] if s["reached"]]
    jumps = [j["ratio"] for ep in episodes for j in ep["switches"]]
    # what the stitch is for: every stretch its own skill and nothing broke down
    clean = [
        not ep["breakdown"] and all(s["matched"] for s in ep["stretches"] if s["reached"])
        for ep in episodes
    ]
    metrics = {
        "episodes": float(len(episodes)),
        "stretches_matched": round(float(np.mean([s["matched"] for s in reached])), 6)
        if reached
        else 0.0,
        "breakdowns": float(sum(bool(ep["breakdown"]) for ep in episodes)),
        "episodes_clean": round(float(np.mean(clean)), 6),
        "reference_accuracy": round(reference.accuracy, 6),
        "max_switch_jump_ratio": round(float(max(jumps)), 6) if jumps else 0.0,
    }
    notes = {
        "starts": f"{config.starts} states, {source}",
        "classifier": (
            f"linear (logistic) classifier on {window}-step windows of stand-alone"
            f" closed-loop rollouts ({config.reference_episodes} per skill), features:"
            f" {M.SKILL_FEATURE_SPACE}"
        ).format(stride=config.stride),
        "switch_jump": "|a_t - a_(t-1)| at a switch over the median step-to-step change",
        "env": env_id,
    }
    return StitchResult(metrics, episodes, notes, schedule, run, env_id, window, list(bounds))


@dataclass
class _Reference:
    """The stand-alone behaviour of every skill: windows, labels and what moving means."""

    classifier: M.SkillClassifier  # fitted on every skill's windows (build checks)
    std: npt.NDArray[np.float64]
    window: int  # states per window
    accuracy: float  # the classifier on held-out stand-alone start states
    movement: float  # median state change over stuck_steps steps, in std units

    @classmethod
    def build(
        cls,
        behaviour: Behaviour,
        env_id: str,
        starts: npt.NDArray[np.floating],
        steps: int,
        window: int,
        std: npt.NDArray[np.floating],
        config: StitchConfig,
    ) -> _Reference:
        feats, labels, groups, moves = [], [], [], []
        for k in range(behaviour.num_skills):
            r = rollout(
                behaviour, k, env_id, starts, max_steps=steps, seed=config.seed,
                replan_every=config.replan_every,
            )  # fmt: skip
            for e in range(len(r.lengths)):
                obs = r.observations[e, : r.lengths[e] + 1]
                for w in _windows(obs, 0, len(obs), window, config.stride):
                    feats.append(M.skill_features(w, std, config.stride))
                    labels.append(k)
                    groups.append(e)
                moves += list(_movement(obs, std, config.stuck_steps))
        if len(set(labels)) < behaviour.num_skills:
            raise UsageError(
                "some skill ended every reference episode before one window",
                hint="shorten the stretches or raise reference_episodes",
            )
        x = np.stack(feats)
        y, g = np.asarray(labels), np.asarray(groups)
        accuracy = M.heldout_accuracy(x, y, g)
        movement = float(np.median(moves)) if moves else 0.0
        std64 = np.asarray(std, dtype=np.float64)
        return cls(M.SkillClassifier(x, y), std64, window, accuracy, movement)

    def classify(self, windows: list[npt.NDArray[np.floating]], stride: int) -> np.ndarray:
        q = np.stack([M.skill_features(w, self.std, stride) for w in windows])
        return self.classifier.predict(q)


def _windows(
    obs: npt.NDArray[np.floating], start: int, end: int, window: int, stride: int
) -> list[npt.NDArray[np.floating]]:
    """Every ``window``-step run of states that starts in [start, end - window], at ``stride``."""
    return [obs[o : o + window] for o in range(start, end - window + 1, stride)]


def _movement(obs: npt.NDArray[np.floating], std: npt.NDArray[np.floating], steps: int) -> Any:
    """Path length in std units of every ``steps``-step run of states."""
    scale = M.std_scale(std)
    step = np.linalg.norm(np.diff(obs / scale, axis=0), axis=1)
    if len(step) < steps:
        return np.zeros(0)
    return np.convolve(step, np.ones(steps), mode="valid")


def _judge(
    run: Rollouts,
    e: int,
    schedule: list[Stretch],
    bounds: npt.NDArray[np.int64],
    reference: _Reference,
    config: StitchConfig,
) -> dict[str, Any]:
    length = int(run.lengths[e])
    obs, actions = run.observations[e, : length + 1], run.actions[e, :length]
    stretches: list[dict[str, Any]] = []
    for j, s in enumerate(schedule):
        end = min(int(bounds[j + 1]), length) + 1  # states of the stretch, its last included
        windows = _windows(obs, int(bounds[j]), end, reference.window, config.stride)
        if not windows:
            stretches.append({"skill": s.skill, "steps": s.steps, "reached": False})
            continue
        predicted = reference.classify(windows, config.stride)
        counts = np.bincount(predicted, minlength=reference.classifier.classes)
        stretches.append(
            {
                "skill": s.skill,
                "steps": s.steps,
                "reached": True,
                "classified_as": int(counts.argmax()),
                "matched": bool(counts.argmax() == s.skill),
                "window_agreement": round(float(counts[s.skill] / len(predicted)), 4),
            }
        )
    change = np.linalg.norm(np.diff(actions, axis=0), axis=1)
    switch_steps = [int(b) for b in bounds[1:-1] if 0 < b < length]
    typical = float(np.median(np.delete(change, [t - 1 for t in switch_steps]))) + 1e-8
    switches = [
        {
            "step": t,
            "jump": round(float(change[t - 1]), 4),
            "ratio": round(change[t - 1] / typical, 4),
        }
        for t in switch_steps
    ]
    return {
        "episode": e,
        "steps": length,
        "success": bool(run.success[e]),
        "stretches": stretches,
        "switches": switches,
        "breakdown": _breakdown(run, e, obs, reference, config),
    }


def _breakdown(
    run: Rollouts, e: int, obs: npt.NDArray[np.floating], reference: _Reference, c: StitchConfig
) -> str | None:
    if not np.isfinite(obs).all():
        return "states stopped being finite"
    if run.lengths[e] < run.observations.shape[1] - 1 and not run.success[e]:
        return f"terminated at step {int(run.lengths[e])} without success (a fall)"
    moves = _movement(obs, reference.std, c.stuck_steps)
    if len(moves) and moves.min() < c.stuck_fraction * reference.movement:
        t = int(moves.argmin())
        return f"stuck from step {t}: moved {moves.min():.3g} std in {c.stuck_steps} steps"
    return None
