"""``didi train-skills``: the DIDI objective, distilling the frozen prior into skills.

    J = E_{z, s_t, tau = pi(s_t, z)} [ log q(z | tau) - log p(z)
                                       + lambda_R R(tau)
                                       - lambda_D || tau - sg(target(tau)) ||^2 ]

The prior term uses the "relabel" reading: noise the policy's segment to a random level
n, denoise it with the frozen prior (``prior_target``: DDIM down to a clean segment, or
the one-step x0 estimate as in the authors' code), and regress the policy output onto
the detached result, weighted equally per n or by SNR_n (``prior_weighting``). For an
x0-predicting prior the one-step SNR-weighted form is the paper's epsilon loss.

``prior_target = "nearest-sample"`` regresses instead onto the nearest of
``bank_samples`` segments sampled from the prior at the same start state (a bank drawn
once, before training, for ``bank_states`` start states). Local denoising only keeps a
segment near the data; the nearest whole sample also pulls each skill onto one of the
prior's modes rather than between them. Which sample is "nearest" also weighs what the
discriminator says (``disc_target``): the skill is pulled to a sample that is near and
that q(z | sample) gives to z, so the diversity term chooses among the prior's own plans
instead of only pushing the policy's segment, which on its own leaves the data before
the skills part along the data's behaviours.

The VAE-DI baselines are this objective with a trajectory VAE as the prior: the target is
decoder(encoder(tau)) for ``vae-di`` and decoder(v), v ~ N(0, I), for ``vae-di-fixed``.
``diffuser`` trains nothing: it publishes a planner over the prior, guided by the
discriminator of a DIDI skills artifact (``guide``).
"""

from __future__ import annotations

import shutil
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F
from pydantic import Field, model_validator

from didi_cli.config import Config
from didi_cli.data.windows import make_segments
from didi_cli.errors import UsageError
from didi_cli.models.diffusion import DiffusionPrior
from didi_cli.models.nets import unet_problem
from didi_cli.models.normalizer import Normalizer
from didi_cli.models.skills import (
    DiscFeature,
    Discriminator,
    InverseDynamics,
    RewardModel,
    SkillPolicy,
)
from didi_cli.models.vae import TrajectoryVAE
from didi_cli.planner import PlannerConfig, require_reward
from didi_cli.store import Artifact, Store, check_name
from didi_cli.train.baselines import ImitationObjective, assign, segment_clusters
from didi_cli.train.loop import (
    Progress,
    finished_run,
    hold_run,
    load_into,
    publish,
    resolve_device,
    run_dir,
    seed_everything,
    set_learning_rate,
    train,
)
from didi_cli.train.prior import (
    DatasetView,
    Prior,
    SegmentBatches,
    load_diffusion_prior,
    load_prior,
    open_dataset,
)

POLICY_FILE = "policy.pt"
DISCRIMINATOR_FILE = "discriminator.pt"
REWARD_FILE = "reward.pt"
INVERSE_DYNAMICS_FILE = "inverse_dynamics.pt"


class SkillConfig(Config):
    """Hyperparameters of ``didi train-skills`` (``--set`` keys).

    Defaults are the best of the runs in results/tuning.md (Push mixtures, K = 4). The
    target is the bank sample (16 prior samples at the same start state) that is near the
    policy's segment and claimed by the skill's discriminator (disc_target); the
    discriminator reads the later states as they are (disc_feature "absolute"), so a skill
    is where it leads. The policy outputs its states as offsets from the given one
    (policy_residual) and its rate falls along a cosine (lr_schedule). Over push-t-mix,
    push-f-mix and push-7-mix at seeds 0-2 (the diversity run's priors): every scripted
    strategy followed by some skill in all 9 runs (purity 0.89-0.95), held-out
    discriminability 0.998-1.000, in-distribution ratio 1.34-1.46 (tuning.md, tenth round;
    with disc_target 0.1 one run followed 3 of the 4 strategies; the earlier defaults,
    absolute outputs at a constant rate and prior_weight 150, left the data at 1.51-1.66).
    The executed action comes from the inverse-dynamics executor (act_by): with the plan's
    own first action the skills stood still in closed loop (tuning.md, fifth round).
    """

    method: Literal["didi", "kmeans-di", "vae-di", "vae-di-fixed", "diffuser", "single"] = "didi"
    skills: int = Field(default=4, ge=1)
    channels: int = Field(default=32, gt=0)
    dim_mults: tuple[int, ...] = (1, 2, 4)
    # later states as offsets from the given one: the plans start at the agent, not at the
    # skill's place some 25-40 px off it (tuning.md, "Seventh round")
    policy_residual: bool = True
    diversity_weight: float = Field(default=1.0, ge=0.0)
    prior_weight: float = Field(default=100.0, ge=0.0)
    # the prior term's weight rises linearly from 0 over the first this many steps: at full
    # strength from step 1 it can hold skills that start alike together, each pulled to the
    # same prior sample, the discriminator at chance (halfcheetah-mix with a reward). Off by
    # default: on push-t-mix 500 steps raised the in-distribution ratio from 1.37 to 1.55
    # (at the earlier defaults, before the residual policy)
    prior_warmup: int = Field(default=0, ge=0)
    reward_weight: float = Field(default=0.0, ge=0.0)  # the reward term, R(tau) per step
    reward_fit_steps: int = Field(default=2000, ge=0)  # R(tau) is fitted before training
    # how the reward acts: "target": it picks, among the prior's samples at a state, the one
    # the policy is pulled to (mean squared distance - reward_weight * R); "gradient": the
    # paper's term, -reward_weight * R(policy output), followed by gradient
    reward_via: Literal["target", "gradient"] = "target"
    prior_target: Literal["ddim", "one-step", "nearest-sample"] = "nearest-sample"
    target_steps: int = Field(default=2, ge=1)
    bank_states: int = Field(default=2048, gt=0)
    bank_samples: int = Field(default=16, gt=1)
    bank_steps: int = Field(default=10, gt=0)
    noise_low: float = Field(default=0.05, ge=0.0, le=1.0)
    noise_high: float = Field(default=0.3, ge=0.0, le=1.0)
    prior_weighting: Literal["equal", "snr"] = "equal"
    random_start_prob: float = Field(default=0.0, ge=0.0, le=1.0)
    disc_noise: float = Field(default=0.45, ge=0.0)
    disc_hidden: int = Field(default=256, gt=0)
    disc_start: bool = False  # the discriminator also sees the segment's first state
    disc_actions: bool = False  # the discriminator also sees the segment's actions
    disc_feature: DiscFeature = "absolute"  # what of the states it reads (models/skills.py)
    # nearest-sample target: the bank sample a skill is pulled to minimises mean squared
    # distance - diversity_weight * disc_target * log q(z | sample): the skill picks the
    # prior's samples its discriminator claims, so diversity acts through a choice among
    # in-data plans as well as through its gradient
    # 0.3: every strategy in all 9 mixture runs, 8 of 9 at 0.1 (tuning.md, tenth round)
    disc_target: float = Field(default=0.3, ge=0.0)
    # how the executed action is read off the policy's segment: "inverse-dynamics": a model
    # fitted on the data's transitions maps (s_t, the plan's state idm_lookahead steps on,
    # at most H - 2, so row 0 has a target) to a_t; "plan": the segment's own actions, as the
    # paper executes them
    act_by: Literal["inverse-dynamics", "plan"] = "inverse-dynamics"
    idm_lookahead: int = Field(default=12, gt=0)
    idm_steps: int = Field(default=3000, gt=0)
    starts: Literal["any", "initial"] = "any"
    # with starts=any: copies of the states in episodes' first `horizon` steps are added to
    # make up this share of the training states (there, behaviours that share a start still
    # part; among all states they are rare)
    early_fraction: float = Field(default=0.0, ge=0.0, lt=1.0)
    batch_size: int = Field(default=64, gt=0)
    learning_rate: float = Field(default=1e-3, gt=0.0)  # halves roughness vs 2e-4 (g1)
    # the policy's rate over the run: "cosine" falls to 0 by the last step, so the policy
    # settles onto its targets (the discriminator keeps its rate: it must keep up with them)
    lr_schedule: Literal["constant", "cosine"] = "cosine"
    disc_learning_rate: float = Field(default=2e-4, gt=0.0)
    steps: int = Field(default=1500, gt=0)
    val_every: int = Field(default=250, gt=0)
    checkpoint_every: int = Field(default=250, gt=0)
    guide: str | None = None  # diffuser: the DIDI skills artifact whose discriminator guides
    planner: PlannerConfig = PlannerConfig()  # diffuser: the planner's settings
    seed: int = 0

    @model_validator(mode="after")
    def _buildable(self) -> SkillConfig:
        problem = unet_problem(self.channels, self.dim_mults)
        if problem:
            raise ValueError(problem)
        if self.noise_low > self.noise_high:
            raise ValueError(
                f"noise_low ({self.noise_low}) cannot exceed noise_high ({self.noise_high})"
            )
        return self


# which prior each method distils (None: the prior's dataset and normaliser only)
PRIOR_MODEL: dict[str, str | None] = {
    "didi": "diffusion",
    "diffuser": "diffusion",
    "vae-di": "vae",
    "vae-di-fixed": "vae",
    "kmeans-di": None,
    "single": None,
}


class DIDIObjective:
    def __init__(
        self,
        prior: Prior,
        policy: SkillPolicy,
        disc: Discriminator,
        reward: RewardModel | None,
        starts: torch.Tensor,
        val_starts: torch.Tensor,
        reward_batches: tuple[SegmentBatches, torch.Tensor] | None,
        config: SkillConfig,
    ) -> None:
        self.prior, self.policy, self.disc, self.reward, self.config = (
            prior,
            policy,
            disc,
            reward,
            config,
        )
        self.bank: torch.Tensor | None = None
        self.val_bank: torch.Tensor | None = None
        if isinstance(prior, DiffusionPrior) and config.prior_target == "nearest-sample":
            # the policy trains on the bank's start states only, each with its samples
            starts, self.bank = self._sample_bank(starts, config.bank_states, config.seed)
            val_starts, self.val_bank = self._sample_bank(val_starts, 256, config.seed + 1)
        self.starts, self.val_starts = starts, val_starts
        self.policy_opt = torch.optim.Adam(policy.parameters(), lr=config.learning_rate)
        self.disc_opt = torch.optim.Adam(disc.parameters(), lr=config.disc_learning_rate)
        self.reward_fit: dict[str, float] = {}
        self.bank_reward: torch.Tensor | None = None
        self.val_bank_reward: torch.Tensor | None = None
        if reward is not None and reward_batches is not None:
            self.reward_fit = fit_reward(reward, *reward_batches, config)
            if self.bank is not None and self.val_bank is not None:
                # the prior's own samples, where R was fitted: rated once, for the target
                self.bank_reward = _rate(reward, self.bank)
                self.val_bank_reward = _rate(reward, self.val_bank)

    @torch.no_grad()
    def _sample_bank(
        self, starts: torch.Tensor, count: int, seed: int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(count start states, (count, S, H, D) prior samples), the same for the same seed,
        so a resumed run regenerates the bank it started with."""
        c = self.config
        with torch.random.fork_rng(devices=[starts.device] if starts.is_cuda else []):
            torch.manual_seed(seed)
            chosen = starts[torch.randperm(starts.shape[0], device=starts.device)[:count]]
            repeated = chosen.repeat_interleave(c.bank_samples, dim=0)
            samples = [self.prior.sample(part, c.bank_steps) for part in repeated.split(1024)]
        bank = torch.cat(samples).reshape(len(chosen), c.bank_samples, *samples[0].shape[1:])
        return chosen, bank

    def modules(self) -> dict[str, torch.nn.Module]:
        mods: dict[str, torch.nn.Module] = {"policy": self.policy, "discriminator": self.disc}
        if self.reward is not None:
            mods["reward"] = self.reward
        return mods

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        opts: dict[str, torch.optim.Optimizer] = {
            "policy": self.policy_opt,
            "discriminator": self.disc_opt,
        }
        return opts

    def _batch(
        self, starts: torch.Tensor, size: int
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        idx = torch.randint(0, starts.shape[0], (size,), device=starts.device)
        z = torch.randint(0, self.config.skills, (size,), device=starts.device)
        return starts[idx], z, idx

    def prior_target(
        self,
        segment: torch.Tensor,
        state: torch.Tensor,
        bank: torch.Tensor | None = None,
        bank_reward: torch.Tensor | None = None,
        z: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(detached target segment, per-sample weight) for the prior regulariser.

        bank: (B, S, H, D) prior samples at each row's start state, for "nearest-sample";
        bank_reward: (B, S) their rewards R(tau) when the reward acts through the target.
        """
        c, prior = self.config, self.prior
        b = segment.shape[0]
        if isinstance(prior, TrajectoryVAE):
            with torch.no_grad():
                if c.method == "vae-di":
                    target = prior.reconstruct(segment.detach())
                else:
                    target = prior.sample(state)
            return target, torch.ones(b, device=segment.device)
        big_n = prior.num_steps
        if bank is not None:
            dist = ((bank - segment.detach()[:, None]) ** 2).mean(dim=(2, 3))
            if bank_reward is not None and c.reward_via == "target":
                dist = dist - c.reward_weight * bank_reward  # near, and rewarding
            claim_weight = c.disc_target * c.diversity_weight
            if claim_weight > 0 and z is not None:
                with torch.no_grad():
                    logq = F.log_softmax(self.disc(bank.flatten(0, 1)), dim=-1)
                claim = logq.reshape(*bank.shape[:2], -1)[torch.arange(b), :, z]  # (B, S)
                dist = dist - claim_weight * claim  # near, and this skill's
            nearest = bank[torch.arange(b, device=bank.device), dist.argmin(dim=1)]
            return nearest, torch.ones(b, device=segment.device)
        low = int(c.noise_low * (big_n - 1))
        high = max(int(c.noise_high * (big_n - 1)), low + 1)
        n = torch.randint(low, high, (b,), device=segment.device)
        noise = torch.randn_like(segment)
        x_n = prior.q_sample(segment.detach(), n, noise)
        # any random start is drawn per sample: pure noise at the last level
        fresh = torch.rand(b, device=segment.device) < c.random_start_prob
        x_n = torch.where(fresh[:, None, None], prior.anchor(state) + noise, x_n)
        n = torch.where(fresh, torch.full_like(n, big_n - 1), n)
        with torch.no_grad():
            if c.prior_target == "ddim":
                target = prior.denoise(x_n, n, state, c.target_steps)
            else:
                target = prior.predict_x0(x_n, n, state)
        if c.prior_weighting == "snr":
            abar = prior.alphas_cumprod[n]
            weight = (abar / (1 - abar)).clamp(max=20.0)
            weight = weight / weight.mean()
        else:
            weight = torch.ones(b, device=segment.device)
        return target, weight

    def _losses(
        self,
        state: torch.Tensor,
        z: torch.Tensor,
        bank: torch.Tensor | None,
        bank_reward: torch.Tensor | None,
        prior_weight: float,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor], torch.Tensor]:
        c = self.config
        onehot = F.one_hot(z, c.skills).float()
        segment = self.policy(state, onehot)
        target, weight = self.prior_target(segment, state, bank, bank_reward, z)
        # row 0 state is the given state in both; its action is the one executed
        err = ((segment - target) ** 2).mean(dim=(1, 2))
        prior_loss = (weight * err).mean()
        logits = self.disc(segment, noise=c.disc_noise)
        # diversity = log q(z|tau) - log p(z) with a uniform p(z)
        diversity = -F.cross_entropy(logits, z) + float(np.log(c.skills))
        total = prior_weight * prior_loss - c.diversity_weight * diversity
        parts = {"loss/prior_reg": prior_loss, "objective/diversity": diversity}
        if self.reward is not None and c.reward_weight > 0:
            r = self.reward(segment).mean()
            if c.reward_via == "gradient" or bank is None:
                total = total - c.reward_weight * r
            parts["objective/reward"] = r
        return total, parts, segment

    def step(self, t: int) -> dict[str, float]:
        c = self.config
        state, z, idx = self._batch(self.starts, c.batch_size)
        bank = self.bank[idx] if self.bank is not None else None
        rated = self.bank_reward[idx] if self.bank_reward is not None else None
        ramp = min(1.0, (t + 1) / c.prior_warmup) if c.prior_warmup > 0 else 1.0
        total, parts, segment = self._losses(state, z, bank, rated, ramp * c.prior_weight)
        set_learning_rate(self.policy_opt, c.learning_rate, c.lr_schedule, t, c.steps)
        self.policy_opt.zero_grad(set_to_none=True)
        total.backward()
        self.policy_opt.step()
        # the discriminator learns on the policy's (detached, noised) segments
        disc_loss = F.cross_entropy(self.disc(segment.detach(), noise=c.disc_noise), z)
        self.disc_opt.zero_grad(set_to_none=True)
        disc_loss.backward()
        self.disc_opt.step()
        out = {k: float(v.detach()) for k, v in parts.items()}
        out["loss/discriminator"] = float(disc_loss.detach())
        return out

    def validate(self) -> dict[str, float]:
        state = torch.get_rng_state()
        torch.manual_seed(4321)
        s, z, idx = self._batch(self.val_starts, 512)
        bank = self.val_bank[idx] if self.val_bank is not None else None
        rated = self.val_bank_reward[idx] if self.val_bank_reward is not None else None
        # the weight only scales the total, which validation does not report
        _, parts, segment = self._losses(s, z, bank, rated, self.config.prior_weight)
        acc = (self.disc(segment).argmax(-1) == z).float().mean()
        torch.set_rng_state(state)
        out = {
            "val/prior_reg": float(parts["loss/prior_reg"]),
            "val/diversity": float(parts["objective/diversity"]),
            "val/train_discriminator_accuracy": float(acc),
            **self.reward_fit,
        }
        if "objective/reward" in parts:
            out["val/reward"] = float(parts["objective/reward"])
        return out


@torch.no_grad()
def _rate(reward: RewardModel, bank: torch.Tensor) -> torch.Tensor:
    flat = bank.flatten(0, 1)
    rated = torch.cat([reward(part) for part in flat.split(4096)])
    return rated.reshape(bank.shape[:2])


def fit_reward(
    reward: RewardModel,
    batches: SegmentBatches,
    targets: torch.Tensor,
    config: SkillConfig,
) -> dict[str, float]:
    """Fits R(tau) to the segments' mean per-step reward before any policy step, then
    freezes it: an untrained reward model would steer the policy at random. Returns its
    fit on a held-out tenth of the segments (R^2; 1 is perfect, 0 predicts the mean)."""
    gen = torch.Generator(device="cpu").manual_seed(config.seed + 7)
    order = torch.randperm(len(batches), generator=gen).to(targets.device)
    held = max(1, len(order) // 10)
    val_idx, train_idx = order[:held], order[held:]
    opt = torch.optim.Adam(reward.parameters(), lr=1e-3)
    for _ in range(config.reward_fit_steps):
        pick = train_idx[torch.randint(0, len(train_idx), (256,), generator=gen).to(order.device)]
        loss = F.mse_loss(reward(batches.take(pick)), targets[pick])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    reward.requires_grad_(False).eval()
    with torch.no_grad():
        pred = torch.cat([reward(batches.take(part)) for part in val_idx.split(4096)])
    truth = targets[val_idx]
    r2 = 1.0 - float(((pred - truth) ** 2).mean() / truth.var().clamp(min=1e-12))
    return {"reward_model/heldout_r2": r2}


def fit_inverse_dynamics(
    idm: InverseDynamics, view: DatasetView, normalizer: Normalizer, config: SkillConfig
) -> dict[str, float]:
    """Fits a_t from (s_t, s_{t+k}) on the training episodes' transitions, then freezes it.
    Returns its fit on the held-out episodes (R^2 of the normalised actions)."""
    dev = next(idm.parameters()).device
    episodes, k = view.episodes, idm.lookahead
    rows = torch.as_tensor(
        np.concatenate([episodes.observations, episodes.actions], axis=1), device=dev
    )
    norm = normalizer.normalize(rows.float())
    states, actions = norm[:, : idm.obs_dim], norm[:, idm.obs_dim :]

    def pairs(ids: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """(rows t, rows k steps on or the episode's last row): near its end an episode's
        actions head for where it ends."""
        first, last = episodes.episode_starts[ids], episodes.episode_ends[ids] - 1
        spans = [np.arange(a, b) for a, b in zip(first, last, strict=True)]
        t = np.concatenate([*spans, np.zeros(0, np.int64)])
        later = np.minimum(t + k, np.repeat(last, last - first))
        return torch.as_tensor(t, device=dev), torch.as_tensor(later, device=dev)

    (train_t, train_l), (val_t, val_l) = pairs(view.train_ids), pairs(view.val_ids)
    if len(train_t) == 0:
        raise UsageError(
            "no training episode has two steps to learn an action from",
            hint="--set act_by=plan to execute the plan's own actions",
        )
    if len(val_t) == 0:
        val_t, val_l = train_t, train_l
    gen = torch.Generator(device="cpu").manual_seed(config.seed + 11)
    opt = torch.optim.Adam(idm.parameters(), lr=1e-3)
    for _ in range(config.idm_steps):
        i = torch.randint(0, len(train_t), (256,), generator=gen).to(dev)
        loss = F.mse_loss(idm(states[train_t[i]], states[train_l[i]]), actions[train_t[i]])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    idm.requires_grad_(False).eval()
    with torch.no_grad():
        pred = idm(states[val_t], states[val_l])
    truth = actions[val_t]
    r2 = 1.0 - float(((pred - truth) ** 2).mean() / truth.var(dim=0).mean().clamp(min=1e-12))
    return {"inverse_dynamics/heldout_r2": r2}


def _start_states(
    view: DatasetView, ids: np.ndarray, starts: str, early_fraction: float = 0.0, horizon: int = 1
) -> np.ndarray:
    episodes = view.episodes
    first = episodes.episode_starts[ids]
    if starts == "initial":
        return episodes.observations[first]
    ends = episodes.episode_ends[ids]
    rows = np.concatenate([np.arange(a, b) for a, b in zip(first, ends, strict=True)])
    if early_fraction > 0:
        early = np.concatenate(
            [np.arange(a, min(a + horizon, b)) for a, b in zip(first, ends, strict=True)]
        )
        copies = round(early_fraction * len(rows) / ((1 - early_fraction) * len(early)))
        rows = np.concatenate([rows, np.tile(early, max(copies, 1))])
    return episodes.observations[rows]


def train_skills(
    store: Store,
    prior_artifact: Artifact,
    config: SkillConfig,
    *,
    name: str | None = None,
    device: str = "auto",
    resume: bool = False,
    fresh: bool = False,
    progress: Progress | None = None,
) -> Artifact:
    """Trains K skills against a frozen prior and publishes ``skills/<name>``."""
    if prior_artifact.manifest.kind != "prior":
        raise UsageError(
            f"{prior_artifact.ref} is a {prior_artifact.manifest.kind}, not a prior",
            hint="pass --prior prior/NAME",
        )
    suffix = "" if config.method == "didi" else f"-{config.method}"
    name = check_name(name or prior_artifact.manifest.name + suffix)
    if config.method == "diffuser":
        return _publish_planner(store, prior_artifact, config, name)
    directory = run_dir(store, "skills", name)
    # everything that can refuse the inputs runs before the run's lock and directory exist
    dev = resolve_device(device)
    seed_everything(config.seed)  # building the prior draws (then discards) an init
    prior = load_prior(prior_artifact)
    # the reward-guided single policy is DIDI's objective with one skill: the same prior and
    # reward terms, no diversity term (log q(z | tau) = 0 with one z)
    guided_single = config.method == "single" and config.reward_weight > 0
    wanted = "diffusion" if guided_single else PRIOR_MODEL[config.method]
    model = "vae" if isinstance(prior, TrajectoryVAE) else "diffusion"
    if wanted is not None and model != wanted:
        raise UsageError(
            f"method {config.method} distils a {wanted} prior; {prior_artifact.ref} is {model}",
            hint=f"train one with didi train-prior --set model={wanted}",
        )
    obs_dim, act_dim, horizon = prior.obs_dim, prior.act_dim, prior.config.horizon
    problem = unet_problem(config.channels, config.dim_mults, horizon)
    if problem:
        raise UsageError(f"config: {problem} (the prior's horizon)", hint="change dim_mults")
    if isinstance(prior, DiffusionPrior):
        for key in ("bank_steps", "target_steps"):
            if getattr(config, key) <= prior.num_steps:
                continue
            if key not in config.model_fields_set:  # a default: as many as the prior has
                config = config.model_copy(update={key: prior.num_steps})
            else:
                raise UsageError(
                    f"config key '{key}' ({getattr(config, key)}) exceeds the prior's "
                    f"diffusion_steps ({prior.num_steps})",
                    hint=f"use --set {key}=N with N <= {prior.num_steps}",
                )
    pc = prior_artifact.manifest.config
    dataset = store.resolve(str(pc["dataset"]))
    view = open_dataset(dataset, float(pc["val_fraction"]), int(pc["seed"]))
    with hold_run(directory):  # from before the bank is sampled to the publish
        done = finished_run(store, "skills", name, directory)
        if done is not None:
            shutil.rmtree(directory, ignore_errors=True)
            if resume:  # the run asked for was published before its directory was removed
                return done
        prior = prior.to(dev).requires_grad_(False)
        if config.method == "single":
            config = config.model_copy(update={"skills": 1})
        policy = SkillPolicy(
            obs_dim,
            act_dim,
            num_skills=config.skills,
            horizon=horizon,
            channels=config.channels,
            dim_mults=config.dim_mults,
            residual=config.policy_residual,
        )
        policy.normalizer.load_state_dict(prior.normalizer.state_dict())
        policy.to(dev)
        objective: DIDIObjective | ImitationObjective
        if wanted is not None:
            objective = _didi_objective(prior, policy, view, config, dev)
        else:
            objective = _imitation_objective(policy, view, config, dev)
        run_config = {
            **config.model_dump(mode="json"),
            "prior": prior_artifact.ref,
            "dataset": dataset.ref,
            "obs_dim": obs_dim,
            "act_dim": act_dim,
            "horizon": horizon,
            "skill_encoding": "one-hot",
            # execute() reads the path from row 1, so row 0 has a target only up to H - 2 on
            "idm_lookahead": max(1, min(config.idm_lookahead, horizon - 2)),
        }
        result = train(
            objective,
            directory=directory,
            config=run_config,
            steps=config.steps,
            checkpoint_every=config.checkpoint_every,
            val_every=config.val_every,
            resume=resume,
            fresh=fresh,
            progress=progress,
        )
        files = {"policy": POLICY_FILE, "discriminator": DISCRIMINATOR_FILE, "reward": REWARD_FILE}
        weights = {files[key]: module.state_dict() for key, module in objective.modules().items()}
        fit: dict[str, float] = {}
        # independent of the policy: fitted once, at the end
        if config.act_by == "inverse-dynamics":
            idm = InverseDynamics(obs_dim, act_dim, int(run_config["idm_lookahead"])).to(dev)
            fit = fit_inverse_dynamics(idm, view, policy.normalizer, config)
            weights[INVERSE_DYNAMICS_FILE] = idm.state_dict()
        metrics = {k: round(v, 6) for k, v in {**result.final, **fit}.items()}
        metrics["steps"] = float(result.steps)
        parents = [
            prior_artifact.as_parent("prior"),
            dataset.as_parent("dataset"),
        ]
        return publish(
            store,
            "skills",
            name,
            result,
            weights=weights,
            config=run_config,
            parents=parents,
            metrics=metrics,
            info={"env": view.env_id},
        )


def _publish_planner(
    store: Store, prior_artifact: Artifact, config: SkillConfig, name: str
) -> Artifact:
    """method=diffuser: a skills artifact that plans with the prior toward a DIDI artifact's
    skills. It holds the guide's discriminator, so it reloads from itself and its prior."""
    if config.guide is None:
        raise UsageError(
            "method=diffuser plans toward the skills of a DIDI skills artifact",
            hint="add --set guide=skills/NAME (trained with --prior " + prior_artifact.ref + ")",
        )
    load_diffusion_prior(prior_artifact, "method=diffuser")
    guide = store.resolve(config.guide)
    gc = guide.manifest.config
    if guide.manifest.kind != "skills" or gc.get("method") != "didi":
        raise UsageError(
            f"{guide.ref} is not a DIDI skills artifact", hint="pass --set guide=skills/NAME"
        )
    if store.resolve(str(gc["prior"])).path != prior_artifact.path:
        raise UsageError(
            f"{guide.ref} was trained against {gc['prior']}, not {prior_artifact.ref}",
            hint=f"pass --prior {gc['prior']}",
        )
    keep = ["skills", "obs_dim", "act_dim", "horizon", "dataset"]
    keep += ["disc_hidden", "disc_start", "disc_actions", "disc_feature", "reward_weight"]
    keep += ["idm_lookahead"]
    run_config = {
        **config.model_dump(mode="json"),
        **{key: gc[key] for key in keep if key in gc},
        "act_by": gc.get("act_by", "plan"),  # it executes as its guide does
        "prior": prior_artifact.ref,
        "guide": guide.ref,
        "skill_encoding": "one-hot",
    }
    require_reward(config.planner, guide.has_file(REWARD_FILE), guide.ref)
    with store.draft("skills", name) as draft:
        shutil.copy(guide.file(DISCRIMINATOR_FILE), draft.dir / DISCRIMINATOR_FILE)
        for extra in (REWARD_FILE, INVERSE_DYNAMICS_FILE):
            if guide.has_file(extra):
                shutil.copy(guide.file(extra), draft.dir / extra)
        draft.config = run_config
        draft.parents = [
            prior_artifact.as_parent("prior"),
            guide.as_parent("guide"),
            store.resolve(str(gc["dataset"])).as_parent("dataset"),
        ]
        draft.metrics = {}
        draft.info = {"env": guide.manifest.info.get("env")}
    assert draft.artifact is not None
    return draft.artifact


def _didi_objective(
    prior: Prior,
    policy: SkillPolicy,
    view: DatasetView,
    config: SkillConfig,
    dev: torch.device,
) -> DIDIObjective:
    obs_dim, act_dim, horizon = prior.obs_dim, prior.act_dim, prior.config.horizon
    disc = Discriminator(
        obs_dim,
        horizon,
        config.skills,
        config.disc_hidden,
        with_start=config.disc_start,
        act_dim=act_dim,
        with_actions=config.disc_actions,
        feature=config.disc_feature,
    ).to(dev)
    reward = (
        RewardModel(horizon, obs_dim, act_dim, config.disc_hidden).to(dev)
        if config.reward_weight > 0
        else None
    )

    def norm_states(raw: np.ndarray) -> torch.Tensor:
        return policy.normalize_state(torch.as_tensor(raw, device=dev))

    val_ids = view.val_ids if len(view.val_ids) else view.train_ids
    early = (config.early_fraction, horizon)
    starts = norm_states(_start_states(view, view.train_ids, config.starts, *early))
    val_starts = norm_states(_start_states(view, val_ids, config.starts, *early))
    reward_batches = None
    if reward is not None:
        segments = make_segments(view.episodes, horizon).subset(view.train_ids)
        batches = SegmentBatches(segments, policy.normalizer, dev)
        rewards = view.episodes.rewards[
            segments.starts[:, None] + np.arange(horizon)[None, :]
        ].mean(axis=1)
        reward_batches = (batches, torch.as_tensor(rewards, device=dev))
    return DIDIObjective(prior, policy, disc, reward, starts, val_starts, reward_batches, config)


def _imitation_objective(
    policy: SkillPolicy, view: DatasetView, config: SkillConfig, dev: torch.device
) -> ImitationObjective:
    """kmeans-di / single: clusters of the training segments, each imitated by its skill."""
    segments = make_segments(view.episodes, policy.horizon)
    train_batches = SegmentBatches(segments.subset(view.train_ids), policy.normalizer, dev)
    labels, centroids = segment_clusters(train_batches, policy.obs_dim, config.skills, config.seed)
    val = None
    if len(view.val_ids):
        val_batches = SegmentBatches(segments.subset(view.val_ids), policy.normalizer, dev)
        val = (val_batches, assign(val_batches, policy.obs_dim, centroids))
    return ImitationObjective(
        policy,
        (train_batches, labels.to(dev)),
        val,
        batch_size=config.batch_size,
        learning_rate=config.learning_rate,
        lr_schedule=config.lr_schedule,
        steps=config.steps,
    )


def load_policy(artifact: Artifact) -> SkillPolicy:
    """Rebuilds the skill policy from its artifact alone."""
    c = artifact.manifest.config
    policy = SkillPolicy(
        int(c["obs_dim"]),
        int(c["act_dim"]),
        num_skills=int(c["skills"]),
        horizon=int(c["horizon"]),
        channels=int(c["channels"]),
        dim_mults=tuple(int(m) for m in c["dim_mults"]),
        residual=bool(c.get("policy_residual", False)),
    )
    load_into(policy, artifact.file(POLICY_FILE))
    return policy.eval()


def load_executor(artifact: Artifact) -> InverseDynamics | None:
    """The artifact's inverse-dynamics executor, or None where it acts by the plan's own
    actions (act_by = "plan", and artifacts from before the executor existed)."""
    c = artifact.manifest.config
    if c.get("act_by", "plan") != "inverse-dynamics":
        return None
    idm = InverseDynamics(int(c["obs_dim"]), int(c["act_dim"]), int(c["idm_lookahead"]))
    load_into(idm, artifact.file(INVERSE_DYNAMICS_FILE))
    return idm.eval()


def load_discriminator(artifact: Artifact) -> Discriminator:
    """Rebuilds a DIDI skills artifact's discriminator from the artifact alone."""
    c = artifact.manifest.config
    disc = Discriminator(
        int(c["obs_dim"]),
        int(c["horizon"]),
        int(c["skills"]),
        int(c["disc_hidden"]),
        with_start=bool(c.get("disc_start", False)),
        act_dim=int(c["act_dim"]),
        with_actions=bool(c.get("disc_actions", False)),
        feature=c.get("disc_feature", "displacement"),
    )
    load_into(disc, artifact.file(DISCRIMINATOR_FILE))
    return disc.eval()


def load_reward(artifact: Artifact) -> RewardModel | None:
    """The skills artifact's reward model R(tau), or None where it was trained without one."""
    if not artifact.has_file(REWARD_FILE):
        return None
    c = artifact.manifest.config
    reward = RewardModel(
        int(c["horizon"]), int(c["obs_dim"]), int(c["act_dim"]), int(c["disc_hidden"])
    )
    load_into(reward, artifact.file(REWARD_FILE))
    return reward.eval()
