"""The contextual skill policy pi(tau | s_t, z) and the discriminator q(z | tau).

The policy maps a normalised state and a skill vector to a whole normalised segment in
one forward pass. Its input is the state repeated over the horizon in the observation
channels and a t/H ramp in the action channels (as in the authors' code); the skill
vector conditions every residual block. The first observation slot of the output is
the given state. With ``residual`` the network outputs each later state as an offset
from the given one: a segment's states differ from its first by a few pixels a step, a
precision an absolute output does not reach (it showed as a jump at row 1).

With ``history`` h > 1 the policy also reads the h - 1 observations before the given one
(as offsets from it), beside the skill vector: a Push observation holds the agent's
position but not its velocity, which the previous one tells.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import nn

from didi_cli.models.nets import TemporalUNet, mlp
from didi_cli.models.normalizer import Normalizer


class SkillPolicy(nn.Module):
    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        *,
        num_skills: int,
        horizon: int,
        channels: int,
        dim_mults: tuple[int, ...],
        residual: bool = False,
        history: int = 1,
    ) -> None:
        super().__init__()
        self.residual, self.history = residual, history
        self.obs_dim, self.act_dim, self.num_skills, self.horizon = (
            obs_dim,
            act_dim,
            num_skills,
            horizon,
        )
        self.skill_embedding = nn.Sequential(
            nn.Linear(num_skills, channels * 4), nn.Mish(), nn.Linear(channels * 4, channels)
        )
        self.history_embedding = (
            nn.Sequential(
                nn.Linear((history - 1) * obs_dim, channels * 4),
                nn.Mish(),
                nn.Linear(channels * 4, channels),
            )
            if history > 1
            else None
        )
        self.net = TemporalUNet(
            in_dim=obs_dim + act_dim,
            out_dim=obs_dim + act_dim,
            cond_dim=channels,
            horizon=horizon,
            channels=channels,
            dim_mults=dim_mults,
        )
        self.normalizer = Normalizer(obs_dim + act_dim)
        # the output layer starts at zero: a fresh U-Net writes per-step noise that a short
        # training does not smooth away, leaving jagged plans (results/discovery.md)
        out_layer = self.net.final[-1]
        assert isinstance(out_layer, nn.Conv1d)
        nn.init.zeros_(out_layer.weight)
        assert out_layer.bias is not None
        nn.init.zeros_(out_layer.bias)

    def forward(
        self, state: torch.Tensor, z: torch.Tensor, past: torch.Tensor | None = None
    ) -> torch.Tensor:
        """state: (B, obs_dim) normalised, z: (B, K) skill vectors, past: (B, history - 1,
        obs_dim) the observations before the state, oldest first, normalised (None: the
        state itself, as at an episode's start) -> (B, H, D) normalised."""
        b = state.shape[0]
        cond = self.skill_embedding(z)
        if self.history_embedding is not None:
            cond = cond + self.history_embedding(past_offsets(state, past, self.history))
        ramp = torch.linspace(0, 1, self.horizon, device=state.device)[None, :, None]
        x = torch.cat(
            [
                state[:, None, :].expand(b, self.horizon, self.obs_dim),
                ramp.expand(b, self.horizon, self.act_dim),
            ],
            dim=-1,
        )
        out = self.net(x, cond)
        if self.residual:  # out of place: a traced copy (didi export) keeps B free
            states = out[:, :, : self.obs_dim] + state[:, None, :]
            out = torch.cat([states, out[:, :, self.obs_dim :]], dim=-1)
        first = torch.cat([state, out[:, 0, self.obs_dim :]], dim=-1)[:, None, :]
        return torch.cat([first, out[:, 1:]], dim=1)

    def normalize_state(self, obs: torch.Tensor) -> torch.Tensor:
        return self.normalizer.normalize_leading(obs)


def past_offsets(state: torch.Tensor, past: torch.Tensor | None, history: int) -> torch.Tensor:
    """(B, (history - 1) * obs_dim): the observations before ``state`` as offsets from it,
    flattened; None (an episode's start) reads as the state itself, offsets 0."""
    if past is None:
        return state.new_zeros(state.shape[0], (history - 1) * state.shape[1])
    return (past - state[:, None, :]).flatten(1)


class MixturePolicy(nn.Module):
    """Imitation as a mixture: from a state (and the ``history`` - 1 observations before
    it) one MLP pass writes ``modes`` whole segments, the logits of which one the data
    continues with, and each mode has a learned per-entry spread. Fitted by the mixture's
    likelihood, the modes split where the data does (round the block on the left or on
    the right) where one regressed segment averages them and stalls between.

    It stands in for a ``SkillPolicy`` whose skills are its modes (``forward(state, z)``
    writes mode z's segment); what acts takes the likeliest mode's (``likeliest``).
    """

    def __init__(
        self, obs_dim: int, act_dim: int, *, modes: int, horizon: int, hidden: int, history: int
    ) -> None:
        super().__init__()
        self.obs_dim, self.act_dim, self.horizon = obs_dim, act_dim, horizon
        self.num_skills = self.modes = modes
        self.history = history
        width = obs_dim + act_dim
        self.net = mlp(history * obs_dim, hidden, modes * (horizon * width + 1), layers=3)
        self.log_std = nn.Parameter(torch.full((modes, horizon, width), -1.0))
        self.normalizer = Normalizer(width)

    def _inputs(self, state: torch.Tensor, past: torch.Tensor | None) -> torch.Tensor:
        if self.history == 1:
            return state
        return torch.cat([state, past_offsets(state, past, self.history)], dim=-1)

    def all_modes(
        self, state: torch.Tensor, past: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, obs_dim) normalised -> every mode's segment (B, modes, H, D), with the states
        as offsets from the given one and row 0's state the given one, and (B, modes)
        logits."""
        b, m, d = state.shape[0], self.modes, self.obs_dim
        out = self.net(self._inputs(state, past))
        logits, flat = out[:, :m], out[:, m:]
        seg = flat.reshape(b, m, self.horizon, d + self.act_dim)
        states = seg[..., :d] + state[:, None, None, :]
        states = torch.cat([state[:, None, None, :].expand(b, m, 1, d), states[:, :, 1:]], dim=2)
        return torch.cat([states, seg[..., d:]], dim=-1), logits

    def forward(
        self, state: torch.Tensor, z: torch.Tensor, past: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Mode z's segment (z one-hot; other vectors blend the modes' segments)."""
        segments, _ = self.all_modes(state, past)
        return (z[:, :, None, None] * segments).sum(dim=1)

    def likeliest(self, state: torch.Tensor, past: torch.Tensor | None = None) -> torch.Tensor:
        """(B, H, D): the segment of the likeliest mode from each state (what acts)."""
        segments, logits = self.all_modes(state, past)
        return segments[torch.arange(state.shape[0], device=state.device), logits.argmax(-1)]

    def nll(
        self, state: torch.Tensor, past: torch.Tensor | None, target: torch.Tensor
    ) -> torch.Tensor:
        """Mean negative log-likelihood per entry of the segments ``target`` (B, H, D),
        row 0's state (given) left out."""
        segments, logits = self.all_modes(state, past)
        log_std = self.log_std.clamp(-7.0, 2.0)
        log_p = -0.5 * ((target[:, None] - segments) / log_std.exp()) ** 2 - log_std
        log_p = log_p[:, :, 1:].flatten(2).sum(-1) + log_p[:, :, 0, self.obs_dim :].sum(-1)
        joint = torch.log_softmax(logits, dim=-1) + log_p
        return -torch.logsumexp(joint, dim=-1).mean() / target[0].numel()

    def normalize_state(self, obs: torch.Tensor) -> torch.Tensor:
        return self.normalizer.normalize_leading(obs)


def displacement_features(segment: torch.Tensor, obs_dim: int) -> torch.Tensor:
    """(B, H, D) normalised -> (B, (H-1) * obs_dim): each later state minus the first."""
    obs = segment[:, :, :obs_dim]
    return (obs[:, 1:] - obs[:, :1]).flatten(1)


DiscFeature = Literal["displacement", "absolute", "final"]


def disc_features(segment: torch.Tensor, obs_dim: int, kind: DiscFeature) -> torch.Tensor:
    """(B, H, D) normalised -> (B, F): what the discriminator reads of a segment's states.

    displacement: each later state minus the first; absolute: the later states
    themselves; final: the last state alone (where the skill leads, DIAYN-style).
    """
    if kind == "displacement":
        return displacement_features(segment, obs_dim)
    if kind == "absolute":
        return segment[:, 1:, :obs_dim].flatten(1)
    return segment[:, -1, :obs_dim]


class Discriminator(nn.Module):
    """q(z | tau): K logits from a feature of a segment's states (``disc_features``).

    ``feature="displacement"`` reads where the states go relative to the first: the same
    motion from any state is the same skill. ``"absolute"`` reads where the states are
    (``"final"``: where the segment ends): a skill is a region the policy leads to from
    wherever it starts, so the same region reached clockwise from one side and
    anticlockwise from the other is one skill (on push-t-mix, k-means on the agent's end
    position in the data's first windows is 97% pure in the scripted strategies, on the
    displacement 45%).

    With ``with_start`` the first state is an input too (never noised): the same
    displacement can mean different behaviours from different states (walking clockwise
    round a block is a push to the left from one side, to the right from the other).
    With ``with_actions`` it also reads the segment's (normalised) actions: closed loop
    executes only the first action of each plan, so skills that differ only in their
    planned states act alike.
    """

    def __init__(
        self,
        obs_dim: int,
        horizon: int,
        num_skills: int,
        hidden: int,
        with_start: bool = False,
        *,
        act_dim: int = 0,
        with_actions: bool = False,
        feature: DiscFeature = "displacement",
    ) -> None:
        super().__init__()
        self.obs_dim, self.with_start, self.with_actions = obs_dim, with_start, with_actions
        self.feature = feature
        rows = 1 if feature == "final" else horizon - 1
        width = (rows + int(with_start)) * obs_dim + int(with_actions) * horizon * act_dim
        self.net = mlp(width, hidden, num_skills)

    def forward(self, segment: torch.Tensor, noise: float = 0.0) -> torch.Tensor:
        features = disc_features(segment, self.obs_dim, self.feature)
        if self.with_actions:
            features = torch.cat([features, segment[:, :, self.obs_dim :].flatten(1)], dim=-1)
        if noise > 0:
            features = features + noise * torch.randn_like(features)
        if self.with_start:
            features = torch.cat([segment[:, 0, : self.obs_dim], features], dim=-1)
        return self.net(features)


class RewardModel(nn.Module):
    """R(tau): the mean per-step reward of a normalised segment, regressed on dataset rewards.

    It reads the segment's first state and its actions, not the later states: those follow
    from the actions, and a policy that could raise R by planning states alone would raise
    it in plans its executed actions never reach (measured on halfcheetah-mix: with the
    whole segment as input, predicted reward rose above the data's best while closed-loop
    returns fell).
    """

    def __init__(self, horizon: int, obs_dim: int, act_dim: int, hidden: int) -> None:
        super().__init__()
        self.obs_dim = obs_dim
        self.net = mlp(obs_dim + horizon * act_dim, hidden, 1)

    def forward(self, segment: torch.Tensor) -> torch.Tensor:
        first = segment[:, 0, : self.obs_dim]
        actions = segment[:, :, self.obs_dim :].flatten(1)
        return self.net(torch.cat([first, actions], dim=-1)).squeeze(-1)


class InverseDynamics(nn.Module):
    """a_t from s_t and the state ``lookahead`` steps later (normalised): how the executed
    action is read off a plan's states.

    A segment model fits its first action only to tens of pixels, and under position
    control (Push) an action a few pixels behind the agent stops it: the plans push the
    block while the executed first actions stand still. The plan's states say where it is
    going; this model, fitted on the data's own transitions, says which action goes there.
    """

    def __init__(self, obs_dim: int, act_dim: int, lookahead: int, hidden: int = 256) -> None:
        super().__init__()
        self.obs_dim, self.act_dim, self.lookahead = obs_dim, act_dim, lookahead
        self.net = mlp(2 * obs_dim, hidden, act_dim)

    def forward(self, state: torch.Tensor, later: torch.Tensor) -> torch.Tensor:
        """(..., obs_dim) and (..., obs_dim) -> (..., act_dim), all normalised."""
        return self.net(torch.cat([state, later - state], dim=-1))

    def execute(self, segment: torch.Tensor) -> torch.Tensor:
        """A normalised plan (B, H, D) with its actions replaced by the ones that follow the
        plan's motion from the given state.

        The plan's rows 1.. are a smooth path, but from a start a few pixels off the given
        state (row 0 is the state itself, written in): aiming row 0's action at the plan's
        later states would walk the agent back to that start first, and a plan that is
        re-made every step then never leaves it. So the path is taken from row 1 on and
        moved to start at the given state, T_j = plan_{j+1} - plan_1 + state, and row j's
        action heads for T_{j+lookahead}. The last rows, with no state that far on, keep
        the plan's actions.
        """
        k, d = self.lookahead, self.obs_dim
        rows = segment.shape[1] - 1 - k  # rows with a target lookahead steps on
        if rows <= 0:
            return segment
        states = segment[:, :, :d]
        path = states[:, 1:] - states[:, 1:2] + states[:, :1]  # (B, H - 1, d), T_0 = state
        actions = self(path[:, :rows], path[:, k : k + rows])
        head = torch.cat([states[:, :rows], actions], dim=-1)
        return torch.cat([head, segment[:, rows:]], dim=1)
