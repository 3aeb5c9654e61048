"""What acts: a behaviour plans segments from states for a skill and acts on the first
step, in raw units. ``Skills`` is the distilled policy (one forward pass); the Diffuser
planner (``didi_cli.skills.planner``) acts behind the same interface."""

from __future__ import annotations

import copy

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from didi_cli.envs import action_bounds, default_execute, simulable
from didi_cli.errors import UsageError
from didi_cli.models.skills import InverseDynamics, MixturePolicy, SkillPolicy
from didi_cli.skills.controller import Controller
from didi_cli.store import Artifact

Array = npt.NDArray[np.float32]


class Behaviour:
    """What acts from a state and a skill: ``plan_batch`` in subclasses; ``plan``, ``act``
    and skill-vector parsing here. Raw units in and out.

    ``skill`` is an index in [0, K) or a skill vector of length K (one-hot for a learned
    skill; convex combinations interpolate between skills).
    """

    obs_dim: int
    act_dim: int
    horizon: int
    device: torch.device
    artifact: Artifact | None = None  # the skills artifact it was loaded from
    env_id: str | None = None  # the simulator of the data it was trained on
    execute: int = 1  # actions of each plan a controller executes before the next plan
    history: int = 1  # observations a plan reads: the current and history - 1 before it

    @property
    def num_skills(self) -> int:
        raise NotImplementedError

    def plan_batch(
        self, obs: npt.ArrayLike, skill: int | npt.ArrayLike, past: npt.ArrayLike | None = None
    ) -> Array:
        """(B, obs_dim) raw states -> (B, H, obs_dim + act_dim) raw segments. ``past``:
        (B, history - 1, obs_dim) raw observations before them, oldest first (None: the
        states themselves, as at an episode's start); read where ``history`` > 1."""
        raise NotImplementedError

    def past_tensor(self, past: npt.ArrayLike | None, batch: int) -> torch.Tensor | None:
        """``past`` as raw tensor rows on the device, shape-checked (None where not read)."""
        if self.history <= 1 or past is None:
            return None
        p = torch.as_tensor(np.asarray(past, dtype=np.float32), device=self.device)
        want = (batch, self.history - 1, self.obs_dim)
        if tuple(p.shape) != want:
            raise UsageError(
                f"past observations must be {want}, got {tuple(p.shape)}",
                hint="pass the observations before each state, oldest first",
            )
        return p

    def observations(self, obs: npt.ArrayLike) -> torch.Tensor:
        """(B, obs_dim) raw states as a tensor on the device, shape-checked."""
        o = torch.as_tensor(np.asarray(obs, dtype=np.float32), device=self.device)
        if o.ndim != 2 or o.shape[1] != self.obs_dim:
            raise UsageError(
                f"observations must be (B, {self.obs_dim}), got {tuple(o.shape)}",
                hint="pass raw environment observations",
            )
        return o

    def skill_vectors(self, skill: int | npt.ArrayLike, batch: int) -> torch.Tensor:
        if isinstance(skill, int | np.integer):
            if not 0 <= int(skill) < self.num_skills:
                raise UsageError(
                    f"skill {skill} is out of range", hint=f"use 0..{self.num_skills - 1}"
                )
            z = torch.zeros(self.num_skills)
            z[int(skill)] = 1.0
        else:
            z = torch.as_tensor(np.asarray(skill, dtype=np.float32))
            if z.shape[-1] != self.num_skills:
                raise UsageError(
                    f"a skill vector needs {self.num_skills} entries, got {z.shape[-1]}",
                    hint="pass an index or a vector of length K",
                )
        z = z.reshape(-1, self.num_skills).to(self.device)
        return z.expand(batch, -1) if z.shape[0] == 1 else z

    def controller(
        self, skill: int | npt.ArrayLike = 0, *, execute: int | None = None
    ) -> Controller:
        """Closed-loop execution for ``skill``, as ``didi evaluate`` measures it: plans
        ``execute`` actions ahead (default: the artifact's own), actions inside the action
        space of the env the data came from."""
        bounds = action_bounds(self.env_id) if simulable(self.env_id) and self.env_id else None
        low, high = bounds if bounds is not None else (None, None)
        return Controller(
            self, skill, execute=self.execute if execute is None else execute, low=low, high=high
        )

    def plan(
        self, obs: npt.ArrayLike, skill: int | npt.ArrayLike = 0, past: npt.ArrayLike | None = None
    ) -> Array:
        """(obs_dim,) -> (H, obs_dim + act_dim); (B, obs_dim) -> (B, H, obs_dim + act_dim).
        ``past``: the observations before (history - 1 of them, oldest first; batched
        alike), where the behaviour reads them."""
        o = np.asarray(obs, dtype=np.float32)
        p = None if past is None else np.asarray(past, dtype=np.float32)
        if p is not None and o.ndim == 1:
            p = p[None]
        out = self.plan_batch(o.reshape(-1, o.shape[-1]), skill, p)
        return out[0] if o.ndim == 1 else out

    def act(
        self, obs: npt.ArrayLike, skill: int | npt.ArrayLike = 0, past: npt.ArrayLike | None = None
    ) -> Array:
        """The first action of the plan: (act_dim,) or (B, act_dim), raw units. Closed
        loop acts through ``controller``, which executes a plan's first ``execute``
        actions and keeps the observations a plan reads."""
        segment = self.plan(obs, skill, past)
        return segment[..., 0, self.obs_dim :]


class Skills(Behaviour):
    """A trained skill library: one policy forward pass per plan, and (where it has one)
    an executor, a small MLP that reads the executed actions off the plan's states.

    Built from modules; ``didi_cli.skills.load_skills`` builds one from an artifact.
    """

    def __init__(
        self,
        policy: SkillPolicy | MixturePolicy,
        executor: InverseDynamics | None = None,
        *,
        env_id: str | None = None,
        artifact: Artifact | None = None,
        device: str = "cpu",
        execute: int | None = None,
    ) -> None:
        self.artifact = artifact
        self.device = torch.device(device)
        self.policy = policy.to(self.device).eval()
        self.executor = executor.to(self.device).eval() if executor is not None else None
        self.history = policy.history
        self.obs_dim, self.act_dim, self.horizon = policy.obs_dim, policy.act_dim, policy.horizon
        self.env_id = env_id
        self.execute = default_execute(env_id, self.horizon) if execute is None else execute
        self.module = SkillsModule(self.policy, self.executor)  # the same weights, one forward

    @property
    def num_skills(self) -> int:
        return 1 if isinstance(self.policy, MixturePolicy) else self.policy.num_skills

    @torch.no_grad()
    def plan_batch(
        self, obs: npt.ArrayLike, skill: int | npt.ArrayLike, past: npt.ArrayLike | None = None
    ) -> Array:
        o = self.observations(obs)
        z = self.skill_vectors(skill, o.shape[0])
        return self.module.plan(o, z, self.past_tensor(past, o.shape[0])).cpu().numpy()

    def as_module(self) -> SkillsModule:
        """``act`` as a torch module (the one ``didi export`` writes): ``module(obs, skill,
        past=None)`` with obs (B, obs_dim) raw, skill (B, K) vectors or (B,) indices, and
        past (B, history - 1, obs_dim) raw where history > 1 -> (B, act_dim) raw actions,
        unclipped, all tensors on the module's device (this one's). A copy in eval mode:
        moving or training it leaves these skills as they are."""
        executor = copy.deepcopy(self.executor) if self.executor is not None else None
        return SkillsModule(copy.deepcopy(self.policy), executor).to(self.device).eval()


class SkillsModule(nn.Module):
    """``Skills.act`` as a module: raw observations (B, obs_dim), skill (B, K) vectors or
    (B,) indices, and for ``history`` > 1 past (B, history - 1, obs_dim) raw observations
    before each state, oldest first (None: the state itself, as at an episode's start)
    -> (B, act_dim) raw actions, unclipped. Tensors on the module's device.

    A mixture imitation has one skill (K = 1) and reads no skill: it acts by its likeliest
    mode, as ``act`` does.
    """

    def __init__(
        self, policy: SkillPolicy | MixturePolicy, executor: InverseDynamics | None = None
    ) -> None:
        super().__init__()
        self.policy, self.executor = policy, executor
        self.mixture = isinstance(policy, MixturePolicy)
        self.obs_dim, self.act_dim, self.horizon = policy.obs_dim, policy.act_dim, policy.horizon
        self.history = policy.history
        self.num_skills = 1 if self.mixture else policy.num_skills

    def plan(
        self, obs: torch.Tensor, skill: torch.Tensor, past: torch.Tensor | None = None
    ) -> torch.Tensor:
        """The whole plan: (B, H, obs_dim + act_dim) raw, as ``Skills.plan_batch``."""
        normalizer = self.policy.normalizer
        state = normalizer.normalize_leading(obs)
        before = normalizer.normalize_leading(past) if past is not None else None
        if isinstance(self.policy, MixturePolicy):  # the mode the data likeliest continues with
            segment = self.policy.likeliest(state, before)
        else:
            segment = self.policy(state, self.skill_vectors(skill), before)
        if self.executor is not None:  # the actions that head for the plan's states
            segment = self.executor.execute(segment)
        return normalizer.unnormalize(segment)

    def skill_vectors(self, skill: torch.Tensor) -> torch.Tensor:
        """(B,) indices as one-hot rows; (B, K) vectors as they are."""
        if skill.dtype in (torch.int64, torch.int32):
            return nn.functional.one_hot(skill.long(), self.num_skills).float()
        return skill

    def forward(
        self, obs: torch.Tensor, skill: torch.Tensor, past: torch.Tensor | None = None
    ) -> torch.Tensor:
        return self.plan(obs, skill, past)[:, 0, self.obs_dim :]
