"""Artifact to object: every module didi trains, rebuilt from its artifact alone (the
manifest's typed record and the weights files it lists)."""

from __future__ import annotations

from pathlib import Path

from pydantic import ValidationError

from didi_cli.errors import DidiError, StoreError, UsageError, first_line
from didi_cli.models.diffusion import DiffusionPrior, PriorConfig
from didi_cli.models.skills import (
    Discriminator,
    InverseDynamics,
    MixturePolicy,
    RewardModel,
    SkillPolicy,
)
from didi_cli.models.vae import TrajectoryVAE
from didi_cli.models.weights import load_into
from didi_cli.skills.behaviour import Behaviour, Skills, SkillsModule
from didi_cli.skills.config import (
    PlannerConfig,
    SkillConfig,
    SkillsRecord,
    prior_record,
    skills_record,
)
from didi_cli.skills.hub import (
    HUB_PREFIX,
    check_files,
    is_export,
    needs_package,
    pull_from_hub,
    read_config,
)
from didi_cli.skills.planner import DiffuserPlanner
from didi_cli.store import Artifact, Store

MODEL_FILE = "model.pt"  # a prior's weights (the EMA of the denoiser, or the VAE)
POLICY_FILE = "policy.pt"
DISCRIMINATOR_FILE = "discriminator.pt"
REWARD_FILE = "reward.pt"
INVERSE_DYNAMICS_FILE = "inverse_dynamics.pt"

Prior = DiffusionPrior | TrajectoryVAE


def build_prior(obs_dim: int, act_dim: int, config: PriorConfig) -> Prior:
    if config.model == "vae":
        return TrajectoryVAE(obs_dim, act_dim, config)
    return DiffusionPrior(obs_dim, act_dim, config)


def load_prior(artifact: Artifact) -> Prior:
    """A prior (diffusion or VAE) from its artifact."""
    record = prior_record(artifact.manifest.config)  # a PriorConfig, with shapes and lineage
    model = build_prior(record.obs_dim, record.act_dim, record)
    load_into(model, artifact.file(MODEL_FILE))
    return model.eval()


def load_diffusion_prior(artifact: Artifact, purpose: str) -> DiffusionPrior:
    """load_prior, refusing a VAE prior with a message that names ``purpose``."""
    prior = load_prior(artifact)
    if not isinstance(prior, DiffusionPrior):
        raise UsageError(
            f"{artifact.ref} is a VAE prior; {purpose} needs a diffusion prior",
            hint="train one with didi train-prior (model=diffusion, the default)",
        )
    return prior


def record_of(artifact: Artifact) -> SkillsRecord:
    """A skills artifact's typed record (its settings, shapes and lineage)."""
    if artifact.manifest.kind != "skills":
        raise UsageError(
            f"{artifact.ref} is a {artifact.manifest.kind}, not a skills artifact",
            hint="pass skills/NAME",
        )
    return skills_record(artifact.manifest.config)


def build_policy(
    r: SkillConfig, obs_dim: int, act_dim: int, horizon: int
) -> SkillPolicy | MixturePolicy:
    """The (untrained) policy of skills with these settings: the skill U-Net, or for a
    mixture imitation (modes > 1) the mixture MLP."""
    if r.modes > 1:
        return MixturePolicy(obs_dim, act_dim, modes=r.modes, horizon=horizon,
                             hidden=r.mixture_hidden, history=r.history)  # fmt: skip
    return SkillPolicy(
        obs_dim,
        act_dim,
        num_skills=r.skills,
        horizon=horizon,
        channels=r.channels,
        dim_mults=r.dim_mults,
        residual=r.policy_residual,
        history=r.history,
    )


def load_policy(artifact: Artifact) -> SkillPolicy | MixturePolicy:
    r = record_of(artifact)
    policy = build_policy(r, r.obs_dim, r.act_dim, r.horizon)
    load_into(policy, artifact.file(POLICY_FILE))
    return policy.eval()


def load_executor(artifact: Artifact) -> InverseDynamics | None:
    """The inverse-dynamics executor, or None where the skills act by the plan's own
    actions (act_by = "plan")."""
    idm = build_executor(record_of(artifact))
    if idm is None:
        return None
    load_into(idm, artifact.file(INVERSE_DYNAMICS_FILE))
    return idm.eval()


def build_executor(r: SkillsRecord) -> InverseDynamics | None:
    """The (untrained) executor of skills with these settings, or None (act_by = plan)."""
    if r.act_by != "inverse-dynamics":
        return None
    return InverseDynamics(r.obs_dim, r.act_dim, r.idm_lookahead)


def load_discriminator(artifact: Artifact) -> Discriminator:
    r = record_of(artifact)
    disc = Discriminator(
        r.obs_dim,
        r.horizon,
        r.skills,
        r.disc_hidden,
        with_start=r.disc_start,
        act_dim=r.act_dim,
        with_actions=r.disc_actions,
        feature=r.disc_feature,
    )
    load_into(disc, artifact.file(DISCRIMINATOR_FILE))
    return disc.eval()


def load_reward(artifact: Artifact) -> RewardModel | None:
    """The reward model R(tau), or None where the skills were trained without one."""
    r = record_of(artifact)
    if not artifact.has_file(REWARD_FILE):
        return None
    reward = RewardModel(r.horizon, r.obs_dim, r.act_dim, r.disc_hidden)
    load_into(reward, artifact.file(REWARD_FILE))
    return reward.eval()


def load_skill_library(artifact: Artifact, device: str = "cpu") -> Skills:
    """The distilled policy of a skills artifact (any method but diffuser)."""
    env = artifact.manifest.info.get("env")
    return Skills(
        load_policy(artifact),
        load_executor(artifact),
        env_id=str(env) if env else None,
        artifact=artifact,
        device=device,
        execute=record_of(artifact).execute,
    )


def load_planner(
    store: Store, artifact: Artifact, config: PlannerConfig | None = None, device: str = "cpu"
) -> DiffuserPlanner:
    """The planner over a skills artifact's prior, guided by its discriminator: a DIDI
    skills artifact, or a diffuser artifact (its settings unless ``config`` is given)."""
    r = record_of(artifact)
    if config is None and r.method == "diffuser":
        config = r.planner
    prior = load_diffusion_prior(store.resolve(r.prior), "the Diffuser planner")
    planner = DiffuserPlanner(
        prior,
        load_discriminator(artifact),
        r.skills,
        config,
        reward=load_reward(artifact),
        executor=load_executor(artifact),
        device=device,
    )
    env = artifact.manifest.info.get("env")
    planner.artifact, planner.env_id = artifact, str(env) if env else None
    planner.execute = r.execute
    return planner


def open_behaviour(store: Store, artifact: Artifact, device: str = "cpu") -> Behaviour:
    """A skills artifact as what acts: the distilled policy, or for ``method = diffuser``
    the planner over its prior."""
    if record_of(artifact).method == "diffuser":
        return load_planner(store, artifact, device=device)
    return load_skill_library(artifact, device)


def load_skills(ref: str, store: str | Path | None = None, device: str = "cpu") -> Behaviour:
    """Loads ``skills/name[@vN]`` (or an artifact directory path) from the store: a
    ``Skills`` library, or a ``DiffuserPlanner`` for a diffuser artifact. A directory
    ``didi export --format safetensors`` wrote, or ``hf://owner/name[@revision]`` (such a
    directory on the Hugging Face Hub), loads as ``Skills`` too."""
    if ref.startswith(HUB_PREFIX):
        return load_export(pull_from_hub(ref), device)
    if is_export(Path(ref)):
        return load_export(Path(ref), device)
    st = Store(store)
    return open_behaviour(st, st.resolve(ref), device)


def load_export(folder: Path, device: str = "cpu") -> Skills:
    """The ``Skills`` of a safetensors export: rebuilt from the skills settings its
    config.json carries, weights checked against their recorded digest."""
    config = read_config(folder)
    if config.get("format") != "safetensors":
        raise UsageError(
            f"{folder} holds a {config.get('format')} export, which runs without didi",
            hint=f"load {config.get('weights')} with its runtime, or export safetensors",
        )
    if not isinstance(config.get("skills_config"), dict):
        raise UsageError(
            f"{folder} was exported from skills built in Python, without their settings",
            hint="export a skills artifact (didi export skills/NAME)",
        )
    needs_package("safetensors")
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    try:  # config.json may come from anywhere (hf://): a bad one is a damaged export
        r = skills_record(config["skills_config"])
        module = SkillsModule(build_policy(r, r.obs_dim, r.act_dim, r.horizon), build_executor(r))
        execute = int(config.get("execute", r.execute))
    except (ValidationError, ValueError, TypeError, DidiError) as exc:
        raise StoreError(
            f"{folder}/config.json is damaged ({first_line(exc)[:200]})",
            hint="export or download it again",
        ) from None
    weights = check_files(folder, config)
    try:
        module.load_state_dict(load_file(str(weights)))
    except (RuntimeError, SafetensorError, OSError) as exc:
        raise StoreError(
            f"{weights} is damaged: it does not fit the model config.json describes "
            f"({first_line(exc)[:200]})",
            hint="export or download it again",
        ) from None
    env = config.get("env_id")
    return Skills(
        module.policy,
        module.executor,
        env_id=str(env) if env else None,
        device=device,
        execute=execute,
    )
