"""The settings of a skills artifact (``didi train-skills``'s keys), and the records the
manifests of prior and skills artifacts keep: the settings plus the shapes and lineage
they were trained with.

Every key has a one-line description; ``--show-config`` prints them and ``docs/method.md``
lists them with where each is measured. A manifest is read back through its record: a key
a skills artifact lacks means what didi did before the key existed (``ABSENT_MEANS``), so
old artifacts load as they were trained.
"""

from __future__ import annotations

from typing import Any, ClassVar, Literal

from pydantic import Field, model_validator

from didi_cli.config import COMPILE_HELP, PRECISION_HELP, Config, Precision
from didi_cli.models.diffusion import PriorConfig
from didi_cli.models.nets import unet_problem
from didi_cli.models.skills import DiscFeature

Method = Literal["didi", "kmeans-di", "vae-di", "vae-di-fixed", "diffuser", "single"]


class PlannerConfig(Config):
    """The Diffuser planner's settings (``--set planner.KEY=...`` of ``method=diffuser``)."""

    steps: int = Field(default=20, gt=0, description="reverse DDIM steps per plan")
    plans: int = Field(default=64, gt=0, description="plans sampled per state; the best acts")
    guide_steps: int = Field(
        default=2, ge=0, description="gradient steps on the guide per reverse step"
    )
    scale: float = Field(default=0.1, ge=0.0, description="size of each guide step")
    unguided_last: int = Field(
        default=2, ge=0, description="the last reverse steps taken without guidance"
    )
    reward_weight: float = Field(
        default=0.0, ge=0.0, description="weight of the guide's reward model R(x0) in the guide"
    )


class SkillConfig(Config):
    """Hyperparameters of ``didi train-skills`` (``--set`` keys)."""

    method: Method = Field(
        default="didi",
        description="didi, or a baseline: kmeans-di, vae-di, vae-di-fixed, diffuser, single",
    )
    skills: int = Field(default=4, ge=1, description="number of skills K")
    channels: int = Field(default=32, gt=0, description="policy U-Net base width")
    dim_mults: tuple[int, ...] = Field(
        default=(1, 2, 4), description="policy U-Net width multiplier per level"
    )
    policy_residual: bool = Field(
        default=True, description="the policy writes later states as offsets from the given one"
    )
    diversity_weight: float = Field(
        default=1.0, ge=0.0, description="weight of the diversity term -log q(z | tau)"
    )
    prior_weight: float = Field(
        default=100.0, ge=0.0, description="weight of the prior term (distance to the target)"
    )
    prior_warmup: int = Field(
        default=0, ge=0, description="steps over which the prior term's weight rises from 0"
    )
    reward_weight: float = Field(
        default=0.0, ge=0.0, description="weight of the reward R(tau); 0 trains no reward model"
    )
    reward_fit_steps: int = Field(
        default=2000, ge=0, description="steps fitting R(tau) to the data before training"
    )
    reward_via: Literal["target", "gradient"] = Field(
        default="target",
        description="the reward picks the target sample (target) or adds -w R(tau) (gradient)",
    )
    prior_target: Literal["ddim", "one-step", "nearest-sample"] = Field(
        default="nearest-sample",
        description="the prior term's target: a bank sample, or the denoised noised segment",
    )
    target_steps: int = Field(
        default=2, ge=1, description="ddim target: DDIM steps from the noised segment"
    )
    bank_states: int = Field(
        default=2048, gt=0, description="nearest-sample: start states the bank is drawn at"
    )
    bank_samples: int = Field(
        default=16, gt=1, description="nearest-sample: prior samples per bank state"
    )
    bank_steps: int = Field(default=10, gt=0, description="nearest-sample: DDIM steps per sample")
    bank_match: Literal["nearest", "matched"] = Field(
        default="matched",
        description="nearest-sample: each skill takes its own nearest sample, or the K skills at "
        "a state take K distinct medoids of its samples (matched)",
    )
    noise_low: float = Field(
        default=0.05, ge=0.0, le=1.0, description="ddim / one-step: lowest noise level drawn"
    )
    noise_high: float = Field(
        default=0.3, ge=0.0, le=1.0, description="ddim / one-step: highest noise level drawn"
    )
    disc_noise: float = Field(
        default=0.45, ge=0.0, description="Gaussian noise on the discriminator's input"
    )
    disc_hidden: int = Field(default=256, gt=0, description="discriminator (and R) hidden width")
    disc_start: bool = Field(
        default=False, description="the discriminator also sees the segment's first state"
    )
    disc_actions: bool = Field(
        default=False, description="the discriminator also sees the segment's actions"
    )
    disc_feature: DiscFeature = Field(
        default="absolute",
        description="what of the later states the discriminator reads: absolute, "
        "displacement, final",
    )
    disc_target: float = Field(
        default=0.3,
        ge=0.0,
        description="nearest-sample: weight of the skill's claim log q(z | sample) in the choice",
    )
    act_by: Literal["inverse-dynamics", "plan"] = Field(
        default="inverse-dynamics",
        description="executed action: read off the plan's path by an inverse-dynamics model, "
        "or the plan's own",
    )
    history: int = Field(
        default=1, ge=1, description="observations the policy reads: the current and h - 1 before"
    )
    modes: int = Field(
        default=1, ge=1, description="single: segments the imitation mixes (an MLP writes all)"
    )
    mixture_hidden: int = Field(
        default=512, gt=0, description="single with modes > 1: the mixture MLP's width"
    )
    horizon: int | None = Field(
        default=None,
        gt=1,
        description="single / kmeans-di: steps of each plan (default: the prior's H, which "
        "DIDI and the other methods distil)",
    )
    ema_decay: float = Field(
        default=0.0,
        ge=0.0,
        lt=1.0,
        description="single / kmeans-di: decay of the published weights' moving average "
        "(0: the trained weights)",
    )
    execute: int | None = Field(
        default=None,
        gt=0,
        description="closed loop: actions of each plan executed before the next (default: "
        "the whole plan, H; 1 on locomotion)",
    )
    idm_lookahead: int = Field(
        default=12, gt=0, description="inverse dynamics: a_t from s_t and s_t+k (at most H - 2)"
    )
    idm_steps: int = Field(default=3000, gt=0, description="inverse dynamics: fitting steps")
    starts: Literal["any", "initial"] = Field(
        default="any", description="training start states: any state, or episodes' first"
    )
    early_fraction: float = Field(
        default=0.0,
        ge=0.0,
        lt=1.0,
        description="starts=any: share of start states drawn from episodes' first H steps",
    )
    batch_size: int = Field(default=64, gt=0, description="start states per step")
    learning_rate: float = Field(default=1e-3, gt=0.0, description="policy Adam rate")
    lr_schedule: Literal["constant", "cosine"] = Field(
        default="cosine", description="policy rate over the run: constant, or a cosine to 0"
    )
    disc_learning_rate: float = Field(
        default=2e-4, gt=0.0, description="discriminator Adam rate (constant)"
    )
    steps: int = Field(default=1500, gt=0, description="training steps")
    val_every: int = Field(default=250, gt=0, description="steps between validations")
    checkpoint_every: int = Field(default=250, gt=0, description="steps between checkpoints")
    precision: Precision = Field(default="auto", description=PRECISION_HELP)
    compile: bool = Field(default=False, description=COMPILE_HELP)
    guide: str | None = Field(
        default=None, description="diffuser: the DIDI skills artifact whose skills it plans for"
    )
    planner: PlannerConfig = Field(
        default=PlannerConfig(), description="diffuser: the planner's settings (planner.KEY)"
    )
    seed: int = Field(default=0, description="random seed")

    # settings that can run but make no sense are refused; a record of a trained artifact
    # loads whatever it holds
    sense_checked: ClassVar[bool] = True

    @model_validator(mode="after")
    def _buildable(self) -> SkillConfig:
        problem = unet_problem(self.channels, self.dim_mults)
        if problem:
            raise ValueError(problem)
        return self

    @model_validator(mode="after")
    def _sensible(self) -> SkillConfig:
        if not self.sense_checked:
            return self
        if self.noise_low > self.noise_high:
            raise ValueError(
                f"noise_low ({self.noise_low}) cannot exceed noise_high ({self.noise_high})"
            )
        # single with a reward is DIDI's objective with one skill (the prior's samples): it
        # reads none of the imitation's settings
        imitation = self.method == "kmeans-di" or (
            self.method == "single" and not self.reward_weight
        )
        what = self.method + (" with reward_weight > 0" if self.method == "single" else "")
        if self.modes > 1 and not (imitation and self.method == "single"):
            raise ValueError(f"modes > 1 mixes the imitation of method=single, not {what}")
        only_imitations = {
            "ema_decay": self.ema_decay > 0,
            "horizon": self.horizon is not None,
            "history > 1": self.history > 1,
        }
        for key, asked in only_imitations.items():
            if asked and not imitation:
                raise ValueError(
                    f"{key} is a setting of an imitation (kmeans-di, or single without a "
                    f"reward), not of {what}"
                )
        return self

    @property
    def policy_skills(self) -> int:
        """The length of the policy's z: the skills, or a mixture's modes."""
        return self.modes if self.modes > 1 else self.skills


class SkillsRecord(SkillConfig):
    """What a skills artifact's manifest holds: its settings, the shapes it acts on and
    what it was trained from."""

    obs_dim: int = Field(gt=0)
    act_dim: int = Field(gt=0)
    horizon: int = Field(gt=1)
    execute: int = Field(gt=0)  # resolved at training: the whole plan where none was asked
    prior: str
    dataset: str
    skill_encoding: Literal["one-hot"] = "one-hot"

    sense_checked: ClassVar[bool] = False  # what an artifact holds, it was trained with


# What a skills manifest without the key was trained with: the key did not exist yet.
ABSENT_MEANS: dict[str, Any] = {
    "policy_residual": False,
    "act_by": "plan",
    "disc_feature": "displacement",
    "lr_schedule": "constant",
    "execute": 1,
    "history": 1,
    "modes": 1,
    "bank_match": "nearest",
}


def skills_record(config: dict[str, Any]) -> SkillsRecord:
    """A skills manifest's config, typed; keys no longer known are dropped."""
    known = {k: v for k, v in config.items() if k in SkillsRecord.model_fields}
    return SkillsRecord.model_validate({**ABSENT_MEANS, **known})


class PriorRecord(PriorConfig):
    """What a prior artifact's manifest holds: its settings, shapes and split."""

    obs_dim: int = Field(gt=0)
    act_dim: int = Field(gt=0)
    dataset: str
    val_episodes: list[int] = Field(default_factory=list)

    sense_checked: ClassVar[bool] = False  # what an artifact holds, it was trained with


def prior_record(config: dict[str, Any]) -> PriorRecord:
    """A prior manifest's config, typed; keys no longer known are dropped."""
    return PriorRecord.model_validate(
        {k: v for k, v in config.items() if k in PriorRecord.model_fields}
    )
