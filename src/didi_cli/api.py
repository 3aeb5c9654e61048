"""The Python API: every stage of the pipeline as a function, and the skills that act.

    import didi_cli as didi
    data = didi.fetch_data("push-t-mix")
    prior = didi.train_prior(data, steps=3000)
    skills = didi.train_skills(prior, skills=4)
    report = didi.evaluate(skills, starts="initial")
    report.metrics["discriminability"]

Each stage takes the previous one's artifact (or a reference, ``"prior/push-t-mix"``),
publishes into ``store`` (default: the input artifact's store, else ``DIDI_STORE``, else
``./artifacts``) exactly what the command of the same name publishes, and returns the
published ``Artifact`` (its ``metrics``, ``path``, ``ref``, ``manifest``). Settings are
keyword arguments, the keys ``--show-config`` lists (``train_skills(prior,
disc_target=0.5)``), over an optional ``config`` file or shipped config's name, as
``--config`` and ``--set`` do.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from didi_cli import config as cfg
from didi_cli.skills import Behaviour, Controller, Skills, load_skills, open_behaviour
from didi_cli.store import Artifact, Store, default_root

__all__ = [
    "Artifact",
    "Behaviour",
    "Controller",
    "Skills",
    "evaluate",
    "fetch_data",
    "finetune",
    "interpolate",
    "load_skills",
    "open_behaviour",
    "stitch",
    "train_prior",
    "train_skills",
]

Ref = str | Artifact
Where = str | Path | None


def _store(store: Where, *inputs: Ref) -> Store:
    """``store``; else the store an input artifact lives in (so that a chain of calls
    stays in one store); else the default."""
    if store is not None:
        return Store(Path(store))
    for ref in inputs:
        if isinstance(ref, Artifact):
            return Store(ref.path.parents[2])  # <root>/<kind>/<name>/v<N>
    return Store(default_root())


def _artifact(store: Store, ref: Ref) -> Artifact:
    return ref if isinstance(ref, Artifact) else store.resolve(ref)


def _config(model: type[cfg.M], config: str | Path | None, settings: Mapping[str, Any]) -> cfg.M:
    return cfg.resolve(
        model, config_file=Path(config) if config is not None else None, overrides=settings
    )


def fetch_data(
    name: str,
    *,
    from_path: str | Path | None = None,
    store: Where = None,
    force: bool = False,
    download: bool = False,
    config: str | Path | None = None,
    **settings: Any,
) -> Artifact:
    """``didi fetch-data``: generate, download or import dataset ``name`` (settings: the
    import's ``format``, ``env``, ..., or the generator's keys and ``seed``)."""
    from didi_cli.data.fetch import fetch

    seed = settings.pop("seed", None)
    fmt, env = settings.pop("format", None), settings.pop("env", None)
    sets = tuple(f"{key}={_toml_value(value)}" for key, value in settings.items())
    return fetch(
        _store(store),
        name,
        from_path=Path(from_path) if from_path is not None else None,
        fmt=fmt,
        env=env,
        seed=seed,
        config_file=Path(config) if config is not None else None,
        sets=sets,
        force=force,
        download_copy=download,
    ).artifact


def train_prior(
    dataset: Ref,
    *,
    store: Where = None,
    name: str | None = None,
    device: str = "auto",
    resume: bool = False,
    fresh: bool = False,
    logger: str = "csv",
    config: str | Path | None = None,
    **settings: Any,
) -> Artifact:
    """``didi train-prior``: the diffusion prior (``model="vae"``: the trajectory VAE)."""
    from didi_cli.models.diffusion import PriorConfig
    from didi_cli.train.prior import train_prior as run

    st = _store(store, dataset)
    conf = _config(PriorConfig, config, settings)
    data = _artifact(st, dataset)
    return run(st, data, conf, name=name, device=device, resume=resume, fresh=fresh, logger=logger)


def train_skills(
    prior: Ref,
    *,
    store: Where = None,
    name: str | None = None,
    device: str = "auto",
    resume: bool = False,
    fresh: bool = False,
    logger: str = "csv",
    config: str | Path | None = None,
    **settings: Any,
) -> Artifact:
    """``didi train-skills``: K skills distilled from the prior (``method=...``: a baseline)."""
    from didi_cli.skills.config import SkillConfig
    from didi_cli.train.didi import train_skills as run

    st = _store(store, prior)
    conf = _config(SkillConfig, config, settings)
    return run(
        st,
        _artifact(st, prior),
        conf,
        name=name,
        device=device,
        resume=resume,
        fresh=fresh,
        logger=logger,
    )


def evaluate(
    *skills: Ref,
    store: Where = None,
    metrics: set[str] | None = None,
    export_to: str | Path | None = None,
    config: str | Path | None = None,
    **settings: Any,
) -> Artifact:
    """``didi evaluate``: one skills artifact's evaluation, or with several the comparison."""
    from didi_cli.eval.evaluate import EvalConfig
    from didi_cli.report.publish import publish_comparison, publish_evaluation

    if not skills:
        raise TypeError("evaluate() needs at least one skills artifact")
    st = _store(store, *skills)
    conf = _config(EvalConfig, config, settings)
    runs = [_artifact(st, ref) for ref in skills]
    if len(runs) > 1:
        return publish_comparison(st, runs, conf, metrics).artifact
    out = Path(export_to) if export_to is not None else None
    return publish_evaluation(st, runs[0], conf, metrics, export_to=out)[0]


def stitch(
    skills: Ref,
    schedule: str,
    *,
    store: Where = None,
    config: str | Path | None = None,
    **settings: Any,
) -> Artifact:
    """``didi stitch``: switch skills mid-episode on ``schedule`` (``"0:40,3:40,0:40"``)."""
    from didi_cli.eval.stitch import StitchConfig
    from didi_cli.report.publish import publish_stitch

    st = _store(store, skills)
    conf = _config(StitchConfig, config, settings)
    return publish_stitch(st, _artifact(st, skills), schedule, conf)[0]


def interpolate(
    skills: Ref,
    start: int,
    end: int,
    *,
    steps: int = 6,
    store: Where = None,
    config: str | Path | None = None,
    **settings: Any,
) -> Artifact:
    """``didi interpolate``: blend z from skill ``start`` to skill ``end``."""
    from didi_cli.eval.interpolate import InterpolateConfig
    from didi_cli.report.publish import publish_interpolation

    st = _store(store, skills)
    conf = _config(InterpolateConfig, config, settings)
    return publish_interpolation(st, _artifact(st, skills), start, end, steps, conf)[0]


def finetune(
    skills: Ref,
    task: str,
    *,
    tasks: int = 50,
    task_seed: int = 0,
    store: Where = None,
    config: str | Path | None = None,
    **settings: Any,
) -> Artifact:
    """``didi finetune``: tune z (or a single policy) on ``task`` (``"push-t"``, ``"push-t:3"``)."""
    from didi_cli.finetune.run import parse_task
    from didi_cli.finetune.search import FinetuneConfig
    from didi_cli.report.publish import publish_finetune

    parse_task(task)
    st = _store(store, skills)
    artifact = _artifact(st, skills)
    if "tune" not in settings and artifact.manifest.config.get("method") == "single":
        settings = {**settings, "tune": "policy"}
    conf = _config(FinetuneConfig, config, settings)
    return publish_finetune(st, artifact, task, conf, tasks=tasks, task_seed=task_seed)[0]


def _toml_value(value: Any) -> str:
    """A keyword argument as the TOML value ``--set`` reads."""
    import tomli_w

    return tomli_w.dumps({"v": value}).split("=", 1)[1].strip()
