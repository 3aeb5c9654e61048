"""Adapting a skill library to downstream tasks: tune only z, or (the baseline) a whole policy.

Both sides get the same budget per task: ``episodes`` interactions with a sparse success
reward (``rl``), or ``demos`` expert demonstrations (``il``).

What is tuned on the z side is a schedule of skill vectors, one per ``z_every`` steps of
the episode (``z_every = 0``: one z for the whole episode, as in the paper). The skills
are places (a skill leads the agent and block to its region and holds them there), so one
z ends where its skill settles, short of most goals; a switch of z starts the agent again
(stitching), and a schedule chains the skills' places into a path (the piece lengths
measured: docs/method.md, ``z_every``).

- z, rl: the K learned skills are tried first (each for the whole episode), then
  schedules of skills at random with Gaussian noise on every entry (z = z_i +
  z_noise * eps per piece), until one succeeds or the budget is spent. A sparse reward
  ranks no failure above another, so this is a random search from the skills over the
  skill space, and it keeps the first schedule that succeeds.
- z, il: each piece of the schedule is the learned skill whose segments fit best the
  demonstrations' windows that start in that piece's steps (the last piece's skill
  holds once a demonstration has ended), then, with ``z_fit_steps``, fitted from there
  by gradient descent, the policy frozen.
- policy, rl: the policy explores with temporally correlated action noise; an episode that
  succeeds is imitated by fine-tuning all the policy's parameters on it.
- policy, il: all parameters fine-tuned on the demonstrations' windows (behaviour cloning).

Episodes of all tasks run together (batched); each task keeps its own z or weights.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
import torch
import torch.nn.functional as F
from pydantic import Field

from didi_cli.config import Config
from didi_cli.eval.rollout import ReplanEvery, Rollouts, episode_limit, rollout
from didi_cli.finetune.tasks import PushTask, expert_demos
from didi_cli.models.skills import MixturePolicy, SkillPolicy
from didi_cli.skills import Skills


class FinetuneConfig(Config):
    """Settings of ``didi finetune`` (``--set`` keys)."""

    mode: Literal["rl", "il"] = Field(
        default="rl", description="rl: a sparse success reward; il: expert demonstrations"
    )
    episodes: int = Field(default=10, gt=0, description="rl: interactions per task")
    demos: int = Field(default=1, gt=0, description="il: demonstrations per task")
    tune: Literal["z", "policy"] = Field(
        default="z", description="tune the skill vector z (policy frozen) or a whole policy"
    )
    fit_steps: int = Field(
        default=100, gt=0, description="policy: fitting steps (il, and imitating an rl success)"
    )
    z_every: int = Field(
        default=20, ge=0, description="z: steps per piece of the z schedule (0: one z)"
    )
    z_fit_steps: int = Field(
        default=0, ge=0, description="il, z: descent steps from the best-fitting skills"
    )
    z_learning_rate: float = Field(default=0.05, gt=0.0, description="il, z: descent rate")
    z_noise: float = Field(
        default=0.5, ge=0.0, description="rl, z: the search's spread around a skill"
    )
    policy_learning_rate: float = Field(default=1e-4, gt=0.0, description="policy: Adam rate")
    batch_size: int = Field(default=16, gt=0, description="windows per task and step")
    action_noise: float = Field(
        default=25.0, ge=0.0, description="rl, policy: exploration noise in px"
    )
    noise_correlation: float = Field(
        default=0.9, ge=0.0, lt=1.0, description="rl, policy: the noise's step-to-step correlation"
    )
    replan_every: ReplanEvery = None
    seed: int = Field(default=0, description="random seed")


@dataclass
class Tuned:
    """Per task: the tuned skill vector (z) or weights (policy), and what tuning saw."""

    z: npt.NDArray[np.float32] | None  # (tasks, pieces, K): a schedule, z_every steps a piece
    weights: list[dict[str, torch.Tensor] | None] | None  # per task, None: unchanged
    found: npt.NDArray[np.bool_]  # rl: a success seen while tuning
    episodes_used: npt.NDArray[np.int64]


def finetune(skills: Skills, tasks: list[PushTask], config: FinetuneConfig) -> Tuned:
    rng = np.random.default_rng(config.seed)
    torch.manual_seed(config.seed)
    if config.tune == "z":
        if config.mode == "rl":
            return _z_rl(skills, tasks, config, rng)
        return _z_il(skills, tasks, config)
    if config.mode == "rl":
        return _policy_rl(skills, tasks, config, rng)
    return _policy_il(skills, tasks, config)


def evaluate_tuned(
    skills: Skills, tasks: list[PushTask], tuned: Tuned, config: FinetuneConfig
) -> npt.NDArray[np.bool_]:
    """Success of one fresh episode per task with what tuning left."""
    if tuned.z is not None:
        return _episodes(skills, tasks, schedule(tuned.z, config), config, seed=10_000).success
    assert tuned.weights is not None
    base = copy.deepcopy(skills.policy.state_dict())
    out = np.zeros(len(tasks), dtype=bool)
    try:
        for i, (task, weights) in enumerate(zip(tasks, tuned.weights, strict=True)):
            skills.policy.load_state_dict(weights if weights is not None else base)
            one = np.ones((1, 1), np.float32)
            out[i] = _episodes(skills, [task], one, config, seed=10_000).success[0]
    finally:
        skills.policy.load_state_dict(base)
    return out


def pieces(config: FinetuneConfig, env_id: str) -> int:
    """How many skill vectors a z schedule holds for an episode of env_id."""
    every = config.z_every
    return 1 if every == 0 else -(-episode_limit(env_id) // every)


def schedule(
    z: npt.NDArray[np.floating], config: FinetuneConfig
) -> npt.NDArray[np.float32] | Callable[[int], npt.NDArray[np.float32]]:
    """(episodes, pieces, K) -> what rollout takes: z per episode, or z per episode at step t."""
    z = np.asarray(z, np.float32)
    if z.shape[1] == 1:
        return z[:, 0]
    every, last = config.z_every, z.shape[1] - 1
    return lambda t: z[:, min(t // every, last)]


def _episodes(
    skills: Skills,
    tasks: list[PushTask],
    skill: npt.NDArray[np.float32] | Callable[[int], npt.NDArray[np.float32]],
    config: FinetuneConfig,
    *,
    seed: int,
    noise: npt.NDArray[np.floating] | None = None,
) -> Rollouts:
    starts = np.stack([np.asarray(t.start) for t in tasks])
    options = [t.scene() for t in tasks]
    return rollout(
        skills, skill, tasks[0].env_id, starts, seed=seed, options=options, noise=noise,
        replan_every=config.replan_every,
    )  # fmt: skip


def _z_rl(
    skills: Skills, tasks: list[PushTask], c: FinetuneConfig, rng: np.random.Generator
) -> Tuned:
    n, k, p = len(tasks), skills.num_skills, pieces(c, tasks[0].env_id)
    z = np.tile(np.eye(k, dtype=np.float32)[0], (n, p, 1))
    found = np.zeros(n, dtype=bool)
    used = np.zeros(n, dtype=np.int64)
    for episode in range(c.episodes):
        todo = np.flatnonzero(~found)
        if todo.size == 0:
            break
        trial = search_trials(episode, k, todo.size, p, c.z_noise, rng)
        run = _episodes(skills, [tasks[t] for t in todo], schedule(trial, c), c, seed=episode)
        used[todo] += 1
        won = run.success
        z[todo[won]] = trial[won]
        found[todo[won]] = True
    return Tuned(z, None, found, used)


def search_trials(
    episode: int, k: int, count: int, pieces: int, noise: float, rng: np.random.Generator
) -> npt.NDArray[np.float32]:
    """The z schedules of the search's episode ``episode`` for ``count`` tasks: the learned
    skills first (one for the whole episode), then per piece a skill at random with
    Gaussian noise on every entry -> (count, pieces, K)."""
    eye = np.eye(k, dtype=np.float32)
    if episode < k:
        return np.tile(eye[episode], (count, pieces, 1))
    i = rng.integers(0, k, (count, pieces))
    return (eye[i] + noise * rng.standard_normal((count, pieces, k))).astype(np.float32)


def _episode_windows(
    skills: Skills, episodes: list[tuple[npt.NDArray[np.floating], npt.NDArray[np.floating]]]
) -> torch.Tensor:
    """Every H-step window of the episodes' (observations, actions), normalised (W, H, D);
    an episode shorter than H holds its last row."""
    h = skills.horizon
    rows = []
    for observations, actions in episodes:
        seg = np.concatenate([observations, actions], axis=1)
        if len(seg) < h:
            seg = np.concatenate([seg, np.repeat(seg[-1:], h - len(seg), axis=0)])
        rows += [seg[t : t + h] for t in range(len(seg) - h + 1)]
    raw = torch.as_tensor(np.stack(rows), dtype=torch.float32)
    return skills.policy.normalizer.normalize(raw)


def _piece_windows(
    skills: Skills, tasks: list[PushTask], c: FinetuneConfig, count: int
) -> list[torch.Tensor]:
    """Per task and piece of a schedule of ``count`` (task-major): the windows of the
    task's demonstrations that start in the piece's steps (``split_pieces``)."""
    out = []
    for t in tasks:
        demos = [
            _episode_windows(skills, [(d.observations, d.actions)])
            for d in expert_demos(t, c.demos, c.seed)
        ]
        out += split_pieces(demos, count, c.z_every)
    return out


def split_pieces(demos: list[torch.Tensor], count: int, every: int) -> list[torch.Tensor]:
    """Each demonstration's windows (one per start step) pooled per piece of ``every``
    steps, ``count`` pieces; a demonstration that has ended gives its last window (one
    piece: all the windows)."""
    if count == 1:
        return [torch.cat(demos)]
    out = []
    for piece in range(count):
        parts = []
        for w in demos:
            low = min(piece * every, len(w) - 1)
            parts.append(w[low : max(low + 1, (piece + 1) * every)])
        out.append(torch.cat(parts))
    return out


def _imitation_loss(
    policy: SkillPolicy | MixturePolicy, windows: torch.Tensor, z: torch.Tensor
) -> torch.Tensor:
    """Per row of z (B, K) and window (B, H, D): the policy's segment against the window."""
    out = policy(windows[:, 0, : policy.obs_dim], z)
    return ((out - windows) ** 2).mean(dim=(1, 2))


def _z_il(skills: Skills, tasks: list[PushTask], c: FinetuneConfig) -> Tuned:
    n, p = len(tasks), pieces(c, tasks[0].env_id)
    z = fit_z(skills.policy, _piece_windows(skills, tasks, c, p), c).reshape(n, p, -1)
    return Tuned(z, None, np.zeros(n, bool), np.zeros(n, np.int64))


def fit_z(
    policy: SkillPolicy | MixturePolicy, windows: list[torch.Tensor], c: FinetuneConfig
) -> npt.NDArray[np.float32]:
    """Per group of normalised demonstration windows: z started at the learned skill that
    fits best, then descended on for ``z_fit_steps``, the policy frozen -> (groups, K)."""
    eye = torch.eye(policy.num_skills)
    policy.requires_grad_(False)
    try:
        with torch.no_grad():
            z = torch.stack([eye[_best_skill(policy, w)] for w in windows])
        z.requires_grad_(True)
        opt = torch.optim.Adam([z], lr=c.z_learning_rate)
        gen = torch.Generator().manual_seed(c.seed)
        for _ in range(c.z_fit_steps):
            picks = [w[torch.randint(0, len(w), (c.batch_size,), generator=gen)] for w in windows]
            zs = z.repeat_interleave(c.batch_size, dim=0)
            loss = _imitation_loss(policy, torch.cat(picks), zs).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    finally:
        policy.requires_grad_(True)
    return z.detach().numpy().astype(np.float32)


def _best_skill(policy: SkillPolicy | MixturePolicy, windows: torch.Tensor) -> int:
    """The learned skill whose segments are nearest the windows."""
    k = policy.num_skills
    eye = torch.eye(k)
    fits = [
        float(_imitation_loss(policy, windows, eye[i].expand(len(windows), k)).mean())
        for i in range(k)
    ]
    return int(np.argmin(fits))


def _fit_policy(
    skills: Skills, windows: torch.Tensor, c: FinetuneConfig, seed: int
) -> dict[str, torch.Tensor]:
    """A copy of the policy fine-tuned (all parameters) on the windows, z = the one skill."""
    policy = copy.deepcopy(skills.policy).train()
    opt = torch.optim.Adam(policy.parameters(), lr=c.policy_learning_rate)
    gen = torch.Generator().manual_seed(seed)
    z = torch.ones(c.batch_size, policy.num_skills)
    for _ in range(c.fit_steps):
        w = windows[torch.randint(0, len(windows), (c.batch_size,), generator=gen)]
        if isinstance(policy, MixturePolicy):  # the mixture is fine-tuned as it was fitted
            loss = policy.nll(w[:, 0, : policy.obs_dim], None, w)
        else:
            loss = F.mse_loss(policy(w[:, 0, : policy.obs_dim], z), w)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return {k: v.detach().clone() for k, v in policy.state_dict().items()}


def _policy_il(skills: Skills, tasks: list[PushTask], c: FinetuneConfig) -> Tuned:
    windows = _piece_windows(skills, tasks, c, 1)
    weights: list[dict[str, torch.Tensor] | None] = [
        _fit_policy(skills, w, c, c.seed + i) for i, w in enumerate(windows)
    ]
    n = len(tasks)
    return Tuned(None, weights, np.zeros(n, bool), np.zeros(n, np.int64))


def _policy_rl(
    skills: Skills, tasks: list[PushTask], c: FinetuneConfig, rng: np.random.Generator
) -> Tuned:
    n, one = len(tasks), np.ones((len(tasks), 1), np.float32)
    found = np.zeros(n, dtype=bool)
    used = np.zeros(n, dtype=np.int64)
    weights: list[dict[str, torch.Tensor] | None] = [None] * n
    steps = episode_limit(tasks[0].env_id)
    for episode in range(c.episodes):
        todo = np.flatnonzero(~found)
        if todo.size == 0:
            break
        noise = _correlated_noise(rng, todo.size, steps, skills.act_dim, c)
        chosen = [tasks[t] for t in todo]
        run = _episodes(skills, chosen, one[todo], c, seed=episode, noise=noise)
        used[todo] += 1
        for row in np.flatnonzero(run.success):  # imitate the success
            t, length = int(todo[row]), int(run.lengths[row])
            won = (run.observations[row, :length], run.actions[row, :length])
            weights[t] = _fit_policy(skills, _episode_windows(skills, [won]), c, c.seed + t)
            found[t] = True
    return Tuned(None, weights, found, used)


def _correlated_noise(
    rng: np.random.Generator, n: int, steps: int, dim: int, c: FinetuneConfig
) -> npt.NDArray[np.float64]:
    """AR(1) noise with stationary std ``action_noise``: pushes that wander, not jitter."""
    rho = c.noise_correlation
    out = np.zeros((n, steps, dim))
    out[:, 0] = rng.normal(0, c.action_noise, (n, dim))
    innovation = c.action_noise * np.sqrt(1 - rho**2)
    for t in range(1, steps):
        out[:, t] = rho * out[:, t - 1] + rng.normal(0, innovation, (n, dim))
    return out
