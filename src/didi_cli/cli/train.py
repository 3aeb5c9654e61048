"""``didi train-prior`` and ``didi train-skills``."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Annotated, Any

import typer
from pydantic import BaseModel
from rich.markup import escape

from didi_cli import config as cfg
from didi_cli import progress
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
    read_piped_ref,
    resolve,
    show_config_option,
    stderr,
    stdout,
    watch,
)
from didi_cli.errors import DidiError, UsageError
from didi_cli.runtime import set_threads, thread_choice
from didi_cli.store import Artifact

if TYPE_CHECKING:
    import torch

NprocOpt = Annotated[
    int | None,
    typer.Option(
        "--nproc",
        help="Train one model with N processes on this node (data parallel: launches itself"
        " through torchrun; default: 1).",
    ),
]


def _steps(default: int) -> Any:
    return typer.Option(
        "--steps", help=f"Training steps, in all (also on --resume; default: {default})."
    )


@contextmanager
def _one_voice() -> Iterator[None]:
    """Under torchrun, rank 0 alone prints: only one JSON object may reach stdout, and
    the other ranks' errors repeat rank 0's (whatever it alone does and fails, they fail
    alike). A rank's own failure that is not a didi error (a bug, a lost peer) is said."""
    from didi_cli.train import distributed

    if distributed.env_rank() == 0:
        yield
        return
    sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - for the rest of this process
    previous = progress.listen(None)
    stderr.quiet = True
    try:
        yield
    except DidiError as exc:
        raise SystemExit(int(exc.code)) from None
    except BaseException:
        stderr.quiet = False
        raise
    finally:
        progress.listen(previous)


def _start(
    threads: int | None, nproc: int | None, device: str, ref_option: str, ref: str
) -> torch.device:
    """Sets the threads; with ``--nproc N`` runs the command again as N processes on this
    node and exits with rank 0's code (``ref``: the input's reference, ``-`` read here);
    else returns the device."""
    from didi_cli.train import distributed
    from didi_cli.train.loop import resolve_device

    free = thread_choice(None)[0] if threads is None else threads
    chosen = set_threads(distributed.per_rank_threads(threads, free))
    if nproc is not None:
        if nproc < 1:
            raise UsageError(f"--nproc must be at least 1, not {nproc}", hint="pass 1 or more")
        if distributed.launched():
            raise UsageError(
                "--nproc under torchrun, which already started the processes",
                hint="leave out --nproc (torchrun's --nproc_per_node says how many)",
            )
        if nproc > 1:
            refs = {ref_option: read_piped_ref()} if ref == "-" else {}
            distributed.relaunch(nproc, refs, threads=max(1, chosen // nproc))
    return resolve_device(device)


@contextmanager
def _joined(dev: torch.device, ref: str) -> Iterator[str]:
    """Every rank in the process group for the command; yields the input's reference, a
    ``-`` read from standard input by rank 0 alone (the others would race it for it)."""
    from didi_cli.train import distributed

    with distributed.joined(dev):
        yield distributed.agree(read_piped_ref) if ref == "-" else ref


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
    nproc: NprocOpt = None,
    logger: LoggerOpt = "csv",
    json_: JsonOpt = False,
) -> None:
    """Train the diffusion prior on dataset segments (publishes prior/NAME); --set model=vae
    trains the trajectory VAE of the VAE-DI baselines."""
    from didi_cli.models.diffusion import PriorConfig
    from didi_cli.train.prior import train_prior as run

    with _one_voice():
        dev = _start(threads, nproc, device, "--dataset", dataset)
        with _joined(dev, dataset) as dataset:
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
                st, data, conf, name=name, device=device, resume=resume, fresh=fresh,
                logger=logger,
            )  # fmt: skip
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
    nproc: NprocOpt = None,
    logger: LoggerOpt = "csv",
    json_: JsonOpt = False,
) -> None:
    """Train K diverse skills against a frozen prior (publishes skills/NAME); --set method=
    kmeans-di|vae-di|vae-di-fixed|diffuser|single builds a baseline instead."""
    from didi_cli.skills.config import SkillConfig
    from didi_cli.train.didi import skills_alike
    from didi_cli.train.didi import train_skills as run

    with _one_voice():
        dev = _start(threads, nproc, device, "--prior", prior)
        with _joined(dev, prior) as prior:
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
                st, prior_artifact, conf, name=name, device=device, resume=resume,
                fresh=fresh, logger=logger,
            )  # fmt: skip
            _report(artifact, json_)
            alike = skills_alike(artifact)
            if alike:
                stderr.print(f"[yellow]warning:[/yellow] {escape(alike)}", soft_wrap=True)
