"""``didi train-prior`` and ``didi train-skills``."""

from __future__ import annotations

from typing import Annotated, Any

import typer
from pydantic import BaseModel

from didi_cli import config as cfg
from didi_cli.cli.common import (
    ConfigOpt,
    DeviceOpt,
    FreshOpt,
    JsonOpt,
    LoggerOpt,
    NameOpt,
    ResumeOpt,
    SeedOpt,
    SetOpt,
    StoreOpt,
    ThreadsOpt,
    emit_json,
    open_store,
    resolve,
    show_config_option,
    stdout,
    watch,
)
from didi_cli.runtime import set_threads
from didi_cli.store import Artifact


def _steps(default: int) -> Any:
    return typer.Option(
        "--steps", help=f"Training steps, in all (also on --resume; default: {default})."
    )


def _report(artifact: Artifact, json_: bool) -> None:
    if json_:
        emit_json(
            {
                "artifact": artifact.ref,
                "path": str(artifact.path),
                "metrics": artifact.manifest.metrics,
            }
        )
        return
    metrics = ", ".join(f"{k}={v:.4g}" for k, v in artifact.manifest.metrics.items())
    stdout.print(f"{artifact.ref}  {artifact.path}\n{metrics}")


def _prior_config() -> type[BaseModel]:
    from didi_cli.models.diffusion import PriorConfig

    return PriorConfig


def train_prior(
    dataset: Annotated[str, typer.Option("--dataset", help="Dataset reference (or - for stdin).")],
    name: NameOpt = None,
    steps: Annotated[int | None, _steps(3000)] = None,
    seed: SeedOpt = None,
    device: DeviceOpt = "auto",
    config: ConfigOpt = None,
    set_: SetOpt = None,
    resume: ResumeOpt = False,
    fresh: FreshOpt = False,
    store: StoreOpt = None,
    show_config: Annotated[bool, show_config_option(_prior_config)] = False,
    threads: ThreadsOpt = None,
    logger: LoggerOpt = "csv",
    json_: JsonOpt = False,
) -> None:
    """Train the diffusion prior on dataset segments (publishes prior/NAME); --set model=vae
    trains the trajectory VAE of the VAE-DI baselines."""
    from didi_cli.models.diffusion import PriorConfig
    from didi_cli.train.prior import train_prior as run

    set_threads(threads)
    st = open_store(store, [dataset])
    data = resolve(st, dataset)
    conf = cfg.resolve(
        PriorConfig,
        config_file=config,
        sets=tuple(set_ or ()),
        overrides={"steps": steps, "seed": seed},
    )
    watch(st, logger)
    artifact = run(
        st, data, conf, name=name, device=device, resume=resume, fresh=fresh, logger=logger
    )
    _report(artifact, json_)


def _skills_config() -> type[BaseModel]:
    from didi_cli.skills.config import SkillConfig

    return SkillConfig


def train_skills(
    prior: Annotated[str, typer.Option("--prior", help="Prior reference (or - for stdin).")],
    skills: Annotated[
        int | None, typer.Option("--skills", help="Number of skills K (default: 4).")
    ] = None,
    name: NameOpt = None,
    steps: Annotated[int | None, _steps(1500)] = None,
    seed: SeedOpt = None,
    device: DeviceOpt = "auto",
    config: ConfigOpt = None,
    set_: SetOpt = None,
    resume: ResumeOpt = False,
    fresh: FreshOpt = False,
    store: StoreOpt = None,
    show_config: Annotated[bool, show_config_option(_skills_config)] = False,
    threads: ThreadsOpt = None,
    logger: LoggerOpt = "csv",
    json_: JsonOpt = False,
) -> None:
    """Train K diverse skills against a frozen prior (publishes skills/NAME); --set method=
    kmeans-di|vae-di|vae-di-fixed|diffuser|single builds a baseline instead."""
    from didi_cli.skills.config import SkillConfig
    from didi_cli.train.didi import train_skills as run

    set_threads(threads)
    st = open_store(store, [prior])
    prior_artifact = resolve(st, prior)
    conf = cfg.resolve(
        SkillConfig,
        config_file=config,
        sets=tuple(set_ or ()),
        overrides={"steps": steps, "seed": seed, "skills": skills},
    )
    watch(st, logger)
    artifact = run(
        st, prior_artifact, conf, name=name, device=device, resume=resume, fresh=fresh,
        logger=logger,
    )  # fmt: skip
    _report(artifact, json_)
