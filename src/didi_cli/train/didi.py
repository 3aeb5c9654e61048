"""``didi train-skills``: the DIDI objective, distilling the frozen prior into skills.

    J = E_{z, s_t, tau = pi(s_t, z)} [ log q(z | tau) - log p(z)
                                       + lambda_R R(tau)
                                       - lambda_D || tau - sg(target(tau)) ||^2 ]

The paper's local form of the prior term (``prior_target = "ddim"`` or ``"one-step"``):
noise the policy's segment to a random level n in [noise_low, noise_high] of the
schedule, denoise it with the frozen prior (DDIM down to a clean segment, or the one-step
x0 estimate as in the authors' code), and regress the policy output onto the detached
result.

``prior_target = "nearest-sample"`` regresses instead onto the nearest of
``bank_samples`` segments sampled from the prior at the same start state (a bank drawn
once, before training, for ``bank_states`` start states). Local denoising only keeps a
segment near the data; the nearest whole sample also pulls each skill onto one of the
prior's modes rather than between them. Which sample is "nearest" also weighs what the
discriminator says (``disc_target``): the skill is pulled to a sample that is near and
that q(z | sample) gives to z, so the diversity term chooses among the prior's own plans
instead of only pushing the policy's segment, which on its own leaves the data before
the skills part along the data's behaviours.

Chosen for each skill on its own, the nearest sample lets skills that start alike share
one: they are pulled together, the discriminator cannot tell them apart and the
diversity term has nothing to push on, so they stay on fewer of the prior's modes than
there are skills. ``bank_match = "matched"`` (the default) shares out instead: each
state's samples are reduced once to K medoids (separate modes get separate ones), each
step plans every skill at each of its states, and the skills there are matched to
distinct medoids, cheapest (nearest, claimed) first. The share of skills the matching
moves off their own nearest choice is logged (``objective/moved_off_nearest``).

The VAE-DI baselines are this objective with a trajectory VAE as the prior: the target is
decoder(encoder(tau)) for ``vae-di`` and decoder(v), v ~ N(0, I), for ``vae-di-fixed``.
``diffuser`` trains nothing: it publishes a planner over the prior, guided by the
discriminator of a DIDI skills artifact (``guide``).
"""

from __future__ import annotations

import shutil

import numpy as np
import torch
import torch.nn.functional as F

from didi_cli.data.view import DatasetView, open_dataset
from didi_cli.data.windows import make_segments
from didi_cli.envs import default_execute
from didi_cli.errors import UsageError
from didi_cli.models.diffusion import DiffusionPrior
from didi_cli.models.nets import unet_problem
from didi_cli.models.normalizer import Normalizer
from didi_cli.models.skills import (
    Discriminator,
    InverseDynamics,
    MixturePolicy,
    RewardModel,
    SkillPolicy,
)
from didi_cli.models.vae import TrajectoryVAE
from didi_cli.progress import phase
from didi_cli.skills.config import SkillConfig, SkillsRecord, prior_record
from didi_cli.skills.load import (
    DISCRIMINATOR_FILE,
    INVERSE_DYNAMICS_FILE,
    POLICY_FILE,
    REWARD_FILE,
    Prior,
    build_policy,
    load_diffusion_prior,
    load_prior,
    record_of,
)
from didi_cli.skills.planner import require_reward
from didi_cli.store import Artifact, Store, check_name
from didi_cli.train import distributed
from didi_cli.train.bank import Bank, BankCache
from didi_cli.train.baselines import ImitationObjective, assign, segment_clusters
from didi_cli.train.frozen import fit_inverse_dynamics, fit_reward, rate
from didi_cli.train.loggers import require as require_logger
from didi_cli.train.loop import (
    Metrics,
    autocast,
    compile_forward,
    hold_run_once,
    publish,
    published_already,
    resolve_device,
    run_dir,
    seed_everything,
    set_learning_rate,
    train,
)
from didi_cli.train.prior import SegmentBatches, Spans

# which prior each method distils (None: the prior's dataset and normaliser only)
PRIOR_MODEL: dict[str, str | None] = {
    "didi": "diffusion",
    "diffuser": "diffusion",
    "vae-di": "vae",
    "vae-di-fixed": "vae",
    "kmeans-di": None,
    "single": None,
}


class StatePool:
    """Start states by number, each normalised as it is drawn from spans of the
    observation rows (a copy of every state would be a second copy of the data's
    observations). Indexed like a tensor of states."""

    def __init__(
        self, observations: np.ndarray, spans: Spans, normalizer: Normalizer, device: torch.device
    ) -> None:
        self.observations = torch.as_tensor(observations, device=device)  # the data's memory
        self.spans, self.normalizer, self.device = spans, normalizer, device

    def __len__(self) -> int:
        return len(self.spans)

    def __getitem__(self, idx: torch.Tensor) -> torch.Tensor:
        rows, _ = self.spans.locate(idx)
        return self.normalizer.normalize_leading(self.observations[rows])


States = torch.Tensor | StatePool

PERMUTED = 1 << 20  # pools up to this many states are permuted whole (8 bytes a state)


def draw_distinct(n: int, count: int, device: torch.device) -> torch.Tensor:
    """min(count, n) distinct numbers below n in random order, from the global stream.

    Up to ``PERMUTED`` a permutation of all n; past it, numbers drawn with replacement
    and repeats dropped, which holds memory of the count, not of n (a permutation of a
    10M-state pool took 80 MB, train-skills' largest step in memory).
    """
    if n <= PERMUTED or count >= n:
        return torch.randperm(n, device=device)[:count]
    picked = torch.empty(0, dtype=torch.long, device=device)
    while len(picked) < count:  # a pass or two: repeats are rare when count << n
        drawn = torch.cat([picked, torch.randint(n, (2 * count,), device=device)])
        values, inverse = torch.unique(drawn, return_inverse=True)
        order = torch.arange(len(drawn), device=device)
        first = torch.full((len(values),), len(drawn), device=device)
        first = first.scatter_reduce(0, inverse, order, reduce="amin")
        picked = drawn[first.sort().values]  # each number once, in the order first drawn
    return picked[:count]


class DIDIObjective:
    def __init__(
        self,
        prior: Prior,
        policy: SkillPolicy,
        disc: Discriminator,
        reward: RewardModel | None,
        starts: States,
        val_starts: States,
        reward_batches: tuple[SegmentBatches, torch.Tensor] | None,
        config: SkillConfig,
        banks: BankCache | None = None,
    ) -> None:
        self.banks = banks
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
            if config.bank_match == "matched":
                # each state's samples reduced once to K representatives the skills share out
                self.bank = medoids(self.bank, config.skills)
                self.val_bank = medoids(self.val_bank, config.skills)
        self.starts, self.val_starts = starts, val_starts
        if config.compile:  # after the bank: the prior's sampling is not compiled
            compile_forward(policy.net)
        self.policy_opt = torch.optim.Adam(policy.parameters(), lr=config.learning_rate)
        self.disc_opt = torch.optim.Adam(disc.parameters(), lr=config.disc_learning_rate)
        self.reward_fit: dict[str, float] = {}
        self.bank_reward: torch.Tensor | None = None
        self.val_bank_reward: torch.Tensor | None = None
        if reward is not None and reward_batches is not None:
            self.reward_fit = fit_reward(
                reward, *reward_batches, config.reward_fit_steps, config.seed
            )
            if self.bank is not None and self.val_bank is not None:
                # the prior's own samples, where R was fitted: rated once, for the target
                self.bank_reward = rate(reward, self.bank)
                self.val_bank_reward = rate(reward, self.val_bank)

    @torch.no_grad()
    def _sample_bank(self, starts: States, count: int, seed: int) -> Bank:
        """(count start states, (count, S, H, D) prior samples), the same for the same seed,
        so a resumed run regenerates the bank it started with; kept in ``banks`` for the
        next run on this prior."""
        c = self.config
        with torch.random.fork_rng(devices=[starts.device] if starts.device.type == "cuda" else []):
            torch.manual_seed(seed)
            chosen = starts[draw_distinct(len(starts), count, starts.device)]
        if self.banks is None:
            return chosen, self._draw_bank(chosen, seed)
        key = self.banks.key(chosen, count=count, seed=seed, samples=c.bank_samples,
                             steps=c.bank_steps, device=starts.device.type)  # fmt: skip
        return self.banks.fetch(key, lambda: (chosen, self._draw_bank(chosen, seed)), starts.device)

    def _draw_bank(self, chosen: torch.Tensor, seed: int) -> torch.Tensor:
        c = self.config
        repeated = chosen.repeat_interleave(c.bank_samples, dim=0)
        with phase("prior samples", len(repeated), unit="samples") as advance:
            # chunks spread over the ranks of a distributed run, each under its own seed:
            # the same bank for any number of processes
            flat = distributed.sample_in_shards(
                lambda part: self.prior.sample(part, c.bank_steps),
                repeated,
                seed=seed,
                chunk=1024,
                advance=advance,
            )
        return flat.reshape(len(chosen), c.bank_samples, *flat.shape[1:])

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

    def _batch(self, starts: States, size: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        k, dev = self.config.skills, starts.device
        if self._matched:  # every skill at each state, rows grouped by state
            count = -(-size // k)
            idx = torch.randint(0, len(starts), (count,), device=dev).repeat_interleave(k)
            z = torch.arange(k, device=dev).repeat(count)
        else:
            idx = torch.randint(0, len(starts), (size,), device=dev)
            z = torch.randint(0, k, (size,), device=dev)
        return starts[idx], z, idx

    @property
    def _matched(self) -> bool:
        return self.bank is not None and self.config.bank_match == "matched"

    def prior_target(
        self,
        segment: torch.Tensor,
        state: torch.Tensor,
        bank: torch.Tensor | None = None,
        bank_reward: torch.Tensor | None = None,
        z: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(detached target segment, (B,) 1 where the matching moved the row off its own
        nearest sample) for the prior regulariser.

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
            return target, segment.new_zeros(b)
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
            own = dist.argmin(dim=1)
            # matched: rows come K at a time, one state's skills, each given its own sample
            chosen = (
                match(dist.reshape(-1, c.skills, dist.shape[1])).flatten() if self._matched else own
            )
            nearest = bank[torch.arange(b, device=bank.device), chosen]
            return nearest, (chosen != own).float()
        low = int(c.noise_low * (big_n - 1))
        high = max(int(c.noise_high * (big_n - 1)), low + 1)
        n = torch.randint(low, high, (b,), device=segment.device)
        noise = torch.randn_like(segment)
        x_n = prior.q_sample(segment.detach(), n, noise)
        with torch.no_grad():
            if c.prior_target == "ddim":
                target = prior.denoise(x_n, n, state, c.target_steps)
            else:
                target = prior.predict_x0(x_n, n, state)
        return target, segment.new_zeros(b)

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
        target, moved = self.prior_target(segment, state, bank, bank_reward, z)
        # row 0 state is the given state in both; its action is the one executed
        prior_loss = ((segment - target) ** 2).mean()
        logits = self.disc(segment, noise=c.disc_noise)
        # diversity = log q(z|tau) - log p(z) with a uniform p(z)
        diversity = -F.cross_entropy(logits, z) + float(np.log(c.skills))
        total = prior_weight * prior_loss - c.diversity_weight * diversity
        parts = {"loss/prior_reg": prior_loss, "objective/diversity": diversity}
        if self._matched:  # how often skills would have shared a sample: collapse pressure
            parts["objective/moved_off_nearest"] = moved.mean()
        if self.reward is not None and c.reward_weight > 0:
            r = self.reward(segment).mean()
            if c.reward_via == "gradient" or bank is None:
                total = total - c.reward_weight * r
            parts["objective/reward"] = r
        return total, parts, segment

    def step(self, t: int) -> Metrics:
        c = self.config
        state, z, idx = self._batch(self.starts, c.batch_size)
        bank = self.bank[idx] if self.bank is not None else None
        rated = self.bank_reward[idx] if self.bank_reward is not None else None
        ramp = min(1.0, (t + 1) / c.prior_warmup) if c.prior_warmup > 0 else 1.0
        with autocast(state.device, c.precision):
            total, parts, segment = self._losses(state, z, bank, rated, ramp * c.prior_weight)
        set_learning_rate(self.policy_opt, c.learning_rate, c.lr_schedule, t, c.steps)
        self.policy_opt.zero_grad(set_to_none=True)
        total.backward()
        self.policy_opt.step()
        # the discriminator learns on the policy's (detached, noised) segments
        with autocast(state.device, c.precision):
            disc_loss = F.cross_entropy(self.disc(segment.detach(), noise=c.disc_noise), z)
        self.disc_opt.zero_grad(set_to_none=True)
        disc_loss.backward()
        self.disc_opt.step()
        out: Metrics = {k: v.detach() for k, v in parts.items()}
        out["loss/discriminator"] = disc_loss.detach()
        return out

    @torch.no_grad()
    def validate(self) -> dict[str, float]:
        # the same states and noise every time, without disturbing the training streams
        # (the device's included: manual_seed reseeds the GPUs too)
        device = self.val_starts.device
        with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
            torch.manual_seed(4321)
            s, z, idx = self._batch(self.val_starts, 512)
            bank = self.val_bank[idx] if self.val_bank is not None else None
            rated = self.val_bank_reward[idx] if self.val_bank_reward is not None else None
            # the weight only scales the total, which validation does not report
            _, parts, segment = self._losses(s, z, bank, rated, self.config.prior_weight)
            acc = (self.disc(segment).argmax(-1) == z).float().mean()
        out = {
            "val/prior_reg": float(parts["loss/prior_reg"]),
            "val/diversity": float(parts["objective/diversity"]),
            "val/train_discriminator_accuracy": float(acc),
            **self.reward_fit,
        }
        for key in ("objective/reward", "objective/moved_off_nearest"):
            if key in parts:
                out["val/" + key.split("/")[1]] = float(parts[key])
        return out


@torch.no_grad()
def medoids(samples: torch.Tensor, k: int, rounds: int = 10) -> torch.Tensor:
    """(N, min(k, S), H, D): k representatives of each state's S samples, k-medoids in
    squared distance seeded by farthest points from the most central sample, so separate
    modes of the prior get separate representatives before one mode gets two."""
    n, s = samples.shape[:2]
    if k >= s:
        return samples
    flat = samples.flatten(2)
    d = torch.cdist(flat, flat) ** 2  # (N, S, S)
    rows = torch.arange(n, device=samples.device)
    chosen = [d.sum(dim=2).argmin(dim=1)]
    closest = d[rows, chosen[0]]
    for _ in range(k - 1):
        chosen.append(closest.argmax(dim=1))
        closest = torch.minimum(closest, d[rows, chosen[-1]])
    centre = torch.stack(chosen, dim=1)  # (N, k)
    for _ in range(rounds):
        member = F.one_hot(d[rows[:, None], centre].argmin(dim=1), k).transpose(1, 2)  # (N,k,S)
        within = (member.float() @ d).masked_fill(member == 0, float("inf"))
        centre = within.argmin(dim=2)
    return samples[rows[:, None], centre]


def match(cost: torch.Tensor) -> torch.Tensor:
    """(P, K) choices: at each of P states, K skills given distinct columns of their
    (P, K, R) costs, greedily cheapest first; columns are reused only when R < K."""
    p, k, r = cost.shape
    copies = -(-k // r)
    if copies > 1:  # a column's later copies cost more than any first one (no host sync)
        step = cost.max() - cost.min() + 1.0
        cost = torch.cat([cost + j * step for j in range(copies)], dim=2)
    else:
        cost = cost.clone()  # masked below
    rows = torch.arange(p, device=cost.device)
    choice = torch.empty(p, k, dtype=torch.long, device=cost.device)
    for _ in range(k):
        flat = cost.flatten(1).argmin(dim=1)
        skill, column = flat // (r * copies), flat % (r * copies)
        choice[rows, skill] = column % r
        cost[rows, skill, :] = float("inf")
        cost[rows, :, column] = float("inf")
    return choice


def _start_states(
    view: DatasetView,
    ids: np.ndarray,
    starts: str,
    normalizer: Normalizer,
    device: torch.device,
    early_fraction: float = 0.0,
    horizon: int = 1,
) -> StatePool:
    """The states skills start from: each episode's first (``initial``), or every state
    of the episodes with the first ``horizon`` of each drawn ``early_fraction`` of the
    time (``any``)."""
    episodes = view.episodes
    first = episodes.episode_starts[ids].astype(np.int64)
    lengths = (episodes.episode_ends[ids] - first).astype(np.int64)
    firsts, counts = [first], [np.ones_like(first) if starts == "initial" else lengths]
    if starts != "initial" and early_fraction > 0:
        early = np.minimum(lengths, horizon)
        copies = round(early_fraction * lengths.sum() / ((1 - early_fraction) * early.sum()))
        firsts += [first] * max(copies, 1)
        counts += [early] * max(copies, 1)
    spans = Spans(np.concatenate(firsts), np.concatenate(counts), device)
    return StatePool(episodes.observations, spans, normalizer, device)


def train_skills(
    store: Store,
    prior_artifact: Artifact,
    config: SkillConfig,
    *,
    name: str | None = None,
    device: str = "auto",
    resume: bool = False,
    fresh: bool = False,
    logger: str = "csv",
) -> Artifact:
    """Trains K skills against a frozen prior and publishes ``skills/<name>``; ``logger``:
    where the curves go besides metrics.csv (``didi_cli.train.loggers``)."""
    require_logger(logger)  # before anything is loaded or written
    if prior_artifact.manifest.kind != "prior":
        raise UsageError(
            f"{prior_artifact.ref} is a {prior_artifact.manifest.kind}, not a prior",
            hint="pass --prior prior/NAME",
        )
    suffix = "" if config.method == "didi" else f"-{config.method}"
    name = check_name(name or prior_artifact.manifest.name + suffix)
    if config.method == "diffuser":  # nothing to train: rank 0 publishes, under torchrun
        with distributed.joined(torch.device("cpu")):
            return distributed.agree(lambda: _publish_planner(store, prior_artifact, config, name))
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
    # an imitation may plan over its own horizon: it reads the prior's normaliser alone
    obs_dim, act_dim = prior.obs_dim, prior.act_dim
    horizon = config.horizon or prior.config.horizon
    problem = unet_problem(config.channels, config.dim_mults, horizon)
    if problem:
        whose = "the horizon" if config.horizon else "the prior's horizon"
        raise UsageError(f"config: {problem} ({whose})", hint="change dim_mults")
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
    if config.execute is not None and config.execute > horizon:
        raise UsageError(
            f"execute ({config.execute}) exceeds the plan's length H = {horizon}",
            hint=f"use --set execute=N with N <= {horizon}",
        )
    pc = prior_record(prior_artifact.manifest.config)
    dataset = store.resolve(pc.dataset)
    with distributed.joined(dev):
        view = open_dataset(dataset, pc.val_fraction, pc.seed, rewards=config.reward_weight > 0)
        # under torchrun: each rank draws its rows of every global batch
        rows, share = distributed.shard(config.batch_size)
        with hold_run_once(directory):  # from before the bank is sampled to the publish
            done = published_already(store, "skills", name, directory, resume=resume)
            if done is not None:
                return done
            prior = prior.to(dev).requires_grad_(False)
            if config.method == "single":
                config = config.model_copy(update={"skills": 1})
            policy = build_policy(config, obs_dim, act_dim, horizon)
            policy.normalizer.load_state_dict(prior.normalizer.state_dict())
            policy.to(dev)
            objective: DIDIObjective | ImitationObjective
            local = config.model_copy(update={"batch_size": rows})
            if wanted is not None:
                assert isinstance(policy, SkillPolicy)  # a mixture is an imitation's (single)
                banks = BankCache(store.root / ".banks", prior_artifact.as_parent("prior").sha256)
                objective = _didi_objective(prior, policy, view, local, dev, banks)
            else:
                objective = _imitation_objective(policy, view, local, dev)
            run_config = SkillsRecord.model_validate(
                {
                    **config.model_dump(),
                    "prior": prior_artifact.ref,
                    "dataset": dataset.ref,
                    "obs_dim": obs_dim,
                    "act_dim": act_dim,
                    "horizon": horizon,
                    "execute": config.execute or default_execute(view.env_id, horizon),
                    # execute() reads the path from row 1, so row 0 has a target only to H - 2
                    "idm_lookahead": max(1, min(config.idm_lookahead, horizon - 2)),
                }
            ).model_dump(mode="json")
            result = train(
                objective,
                directory=directory,
                config=run_config,
                steps=config.steps,
                checkpoint_every=config.checkpoint_every,
                val_every=config.val_every,
                resume=resume,
                fresh=fresh,
                logger=logger,
                description="train-skills",
                share=share,
            )
            files = {
                "policy": POLICY_FILE,
                "discriminator": DISCRIMINATOR_FILE,
                "reward": REWARD_FILE,
            }
            weights = {
                files[key]: module.state_dict()
                for key, module in objective.modules().items()
                if key in files  # an imitation's trained weights stay behind its average
            }

            def fit_idm() -> dict[str, float]:
                # independent of the policy: fitted once, at the end
                if config.act_by != "inverse-dynamics":
                    return {}
                idm = InverseDynamics(obs_dim, act_dim, int(run_config["idm_lookahead"])).to(dev)
                fit = fit_inverse_dynamics(
                    idm, view, policy.normalizer, config.idm_steps, config.seed
                )
                weights[INVERSE_DYNAMICS_FILE] = idm.state_dict()
                return fit

            fit = distributed.agree(fit_idm)  # rank 0's weights alone are published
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


def skills_alike(artifact: Artifact) -> str | None:
    """A line when a DIDI run's skills came out alike: its discriminator, on the last
    validation, tells them apart at most twice as often as chance."""
    metrics, config = artifact.manifest.metrics, artifact.manifest.config
    accuracy, k = metrics.get("val/train_discriminator_accuracy"), int(config.get("skills", 1))
    if accuracy is None or k < 2 or accuracy > 2 / k:
        return None
    hint = "" if config.get("bank_match") == "matched" else "; try --set bank_match=matched"
    return (
        f"{artifact.ref}: the skills came out alike (told apart {accuracy:.0%} of the time, "
        f"chance {1 / k:.0%}){hint}, or more --steps"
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
    g = record_of(guide)
    if g.method != "didi":
        raise UsageError(
            f"{guide.ref} is not a DIDI skills artifact", hint="pass --set guide=skills/NAME"
        )
    if store.resolve(g.prior).path != prior_artifact.path:
        raise UsageError(
            f"{guide.ref} was trained against {g.prior}, not {prior_artifact.ref}",
            hint=f"pass --prior {g.prior}",
        )
    # the planner acts on the guide's skills with the guide's discriminator and executor
    kept = ("skills", "obs_dim", "act_dim", "horizon", "dataset", "disc_hidden", "disc_start",
            "disc_actions", "disc_feature", "reward_weight", "idm_lookahead", "act_by")  # fmt: skip
    run_config = SkillsRecord.model_validate(
        {
            **config.model_dump(),
            **{key: getattr(g, key) for key in kept},
            "prior": prior_artifact.ref,
            "guide": guide.ref,
            "execute": config.execute or g.execute,  # by default, as the guide acts
        }
    ).model_dump(mode="json")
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
            store.resolve(g.dataset).as_parent("dataset"),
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
    banks: BankCache | None = None,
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

    val_ids = view.val_ids if len(view.val_ids) else view.train_ids
    pool = (config.starts, policy.normalizer, dev, config.early_fraction, horizon)
    starts = _start_states(view, view.train_ids, *pool)
    val_starts = _start_states(view, val_ids, *pool)
    reward_batches = None
    if reward is not None:
        segments = make_segments(view.episodes, horizon).subset(view.train_ids)
        batches = SegmentBatches(segments, policy.normalizer, dev)
        # each window's mean step reward from running sums (no index of every window's rows)
        summed = np.concatenate([[0.0], np.cumsum(view.episodes.rewards, dtype=np.float64)])
        first = segments.starts
        rewards = ((summed[first + horizon] - summed[first]) / horizon).astype(np.float32)
        reward_batches = (batches, torch.as_tensor(rewards, device=dev))
    return DIDIObjective(
        prior, policy, disc, reward, starts, val_starts, reward_batches, config, banks
    )


def _imitation_objective(
    policy: SkillPolicy | MixturePolicy,
    view: DatasetView,
    config: SkillConfig,
    dev: torch.device,
) -> ImitationObjective:
    """kmeans-di / single: clusters of the training segments, each imitated by its skill
    (single with modes > 1: one mixture). Segments start at every step, the last ones
    padded, so the policy learns to act up to an episode's final states."""
    segments = make_segments(view.episodes, policy.horizon, pad_end=True)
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
        precision=config.precision,
        compile=config.compile,
        ema_decay=config.ema_decay,
    )
