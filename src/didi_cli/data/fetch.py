"""``didi fetch-data``: get a dataset (generate, download or import) and publish it."""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

from didi_cli import config as cfg
from didi_cli.data.download import Progress, download
from didi_cli.data.episodes import Episodes, EvalLabels, write_episodes
from didi_cli.data.importers import FORMATS, Imported, import_path
from didi_cli.data.registry import DatasetEntry, load_registry
from didi_cli.data.stats import summarize
from didi_cli.errors import IntegrityError, UsageError
from didi_cli.store import Artifact, Parent, Store, check_name, sha256_tree
from didi_cli.version import __version__

DATA_FILE = "data.h5"
_QUIET_NOTES = ("minari_file", "observation_key")  # where the data came from: in the manifest
Log = Callable[[str], None]


class ImportConfig(cfg.Config):
    """Options of an import or download (``--set`` keys)."""

    format: str | None = Field(
        default=None, description="d4rl, minari or zarr (default: detected from the file)"
    )
    env: str | None = Field(default=None, description="the simulator the data comes from")
    member: str | None = Field(
        default=None, description="zarr: the store's folder inside a directory or archive"
    )


@dataclass(frozen=True)
class Fetched:
    artifact: Artifact
    reused: bool


def artifact_name(name: str) -> str:
    """Minari ids (mujoco/halfcheetah/medium-v0) become one store name."""
    return check_name(name.strip("/").replace("/", "-"))


def minari_root() -> Path:
    return Path(os.environ.get("MINARI_DATASETS_PATH") or Path.home() / ".minari" / "datasets")


def fetch(
    store: Store,
    name: str,
    *,
    from_path: Path | None = None,
    fmt: str | None = None,
    env: str | None = None,
    seed: int | None = None,
    config_file: Path | None = None,
    sets: tuple[str, ...] = (),
    force: bool = False,
    log: Log = lambda _: None,
    download_progress: Progress | None = None,
    episode_progress: Callable[[int, int], None] | None = None,
) -> Fetched:
    """Generates, downloads or imports dataset ``name`` and publishes ``dataset/<name>``."""
    entry = load_registry().get(name)
    if fmt is not None and fmt not in FORMATS:
        raise UsageError(f"unknown format '{fmt}'", hint=f"use one of: {', '.join(FORMATS)}")
    if entry is None and from_path is None:
        if "/" in name and (minari_root() / name).is_dir():
            from_path = minari_root() / name
        else:
            raise UsageError(
                f"unknown dataset '{name}'",
                hint="see `didi fetch-data --list`, or import a local copy with --from PATH",
            )
    if entry is not None and entry.format == "generated" and from_path is None:
        return _generate(store, entry, seed, config_file, sets, force, log, episode_progress)
    if seed is not None and (entry is None or entry.format != "generated"):
        log(f"note: --seed has no effect on '{name}' (it is not generated)")
    preset = {
        "format": entry.format if entry else None,
        "env": entry.env if entry else None,
        "member": entry.member if entry else None,
    }
    if entry is not None and entry.format == "generated":
        preset["format"] = None  # a local copy of generated data is in one of the file formats
    conf = cfg.resolve(
        ImportConfig,
        preset=preset,
        config_file=config_file,
        sets=sets,
        overrides={"format": fmt, "env": env},
    )
    if from_path is not None:
        parent, imported = _import_local(from_path, entry, conf)
    else:
        assert entry is not None and entry.url is not None
        hint = f"download {entry.url} elsewhere and run `didi fetch-data {name} --from PATH`"
        log(f"downloading {entry.url}")
        got = download(
            entry.url,
            store.downloads,
            filename=entry.filename,
            sha256=entry.sha256,
            from_hint=hint,
            progress=download_progress,
        )
        if got.recorded:
            log(
                f"recorded sha256 {got.sha256} for {entry.url} "
                "(first download: later ones are checked against it)"
            )
        parent = Parent(ref=entry.url, sha256=got.sha256, role="source")
        imported = import_path(got.path, conf.format, member=conf.member)
    for key, note in imported.notes.items():
        if key not in _QUIET_NOTES:  # what the import changed or assumed is said out loud
            log(f"note: {key.replace('_', ' ')}: {note}")
    config = {"source": parent.ref, **conf.model_dump(mode="json")}
    existing = _reusable(store, artifact_name(name), config, [parent], force, log)
    if existing is not None:
        return Fetched(existing, reused=True)
    episodes = _with_rewards(imported, conf.env, log)
    return _publish(
        store,
        artifact_name(name),
        episodes,
        None,
        config,
        [parent],
        {
            "description": entry.description if entry else f"imported from {parent.ref}",
            "env": conf.env,
            "notes": imported.notes,
        },
        log,
    )


def _import_local(
    path: Path, entry: DatasetEntry | None, conf: ImportConfig
) -> tuple[Parent, Imported]:
    path = path.expanduser()
    imported = import_path(path, conf.format, member=conf.member)
    digest = sha256_tree(path)
    # A single file in the upstream format is the upstream file: it must match its digest.
    same_kind = path.is_file() and entry is not None and path.suffix == Path(entry.filename).suffix
    if same_kind and entry is not None and entry.sha256 and digest != entry.sha256:
        raise IntegrityError(
            f"checksum mismatch for {path}: expected sha256 {entry.sha256[:16]}..., "
            f"got {digest[:16]}...",
            hint="the local copy is damaged or a different file: get a good copy",
        )
    return Parent(ref=str(path.resolve()), sha256=digest, role="source"), imported


def _with_rewards(imported: Imported, env_id: str | None, log: Log) -> Episodes:
    """Derives rewards from the simulator where the source has none (Push: goal coverage)."""
    episodes = imported.episodes
    if imported.has_rewards:
        return episodes
    from didi_cli.envs import push_shape

    shape = push_shape(env_id)
    if shape is None:
        imported.notes["rewards"] = "absent in the source; stored as zeros"
        log("note: the source has no rewards and no simulator to derive them; stored zeros")
        return episodes
    from didi_cli.envs.shapes import coverage_of_poses, reward_from_coverage

    # The reward of transition t is scored on the state it leads to; the last step of an
    # episode has no recorded successor, so it is scored on its own state.
    next_index = np.arange(1, episodes.num_transitions + 1)
    next_index[episodes.episode_ends - 1] = episodes.episode_ends - 1
    cov = coverage_of_poses(shape, episodes.observations[next_index, 2:5].astype(np.float64))
    rewards = np.asarray(reward_from_coverage(cov), dtype=np.float32)
    success = cov > 0.95
    ends = episodes.episode_ends - 1
    terminals = np.zeros_like(episodes.terminals)
    terminals[ends] = success[ends]
    imported.notes["rewards"] = f"derived from {env_id} goal coverage of the next state"
    return replace(
        episodes, rewards=rewards, terminals=terminals, timeouts=episodes.timeouts & ~terminals
    )


def _generate(
    store: Store,
    entry: DatasetEntry,
    seed: int | None,
    config_file: Path | None,
    sets: tuple[str, ...],
    force: bool,
    log: Log,
    progress: Callable[[int, int], None] | None,
) -> Fetched:
    from didi_cli.data.generators import GENERATORS

    assert entry.generator is not None
    model, generate = GENERATORS[entry.generator]
    conf = cfg.resolve(
        model, preset=entry.params, config_file=config_file, sets=sets, overrides={"seed": seed}
    )
    config = {"generator": entry.generator, **conf.model_dump(mode="json")}
    existing = _reusable(store, artifact_name(entry.name), config, [], force, log)
    if existing is not None:
        return Fetched(existing, reused=True)
    log(f"generating {entry.name} (seed {config.get('seed')}, {config.get('episodes')} episodes)")
    episodes, labels = generate(conf, progress)
    return _publish(
        store,
        artifact_name(entry.name),
        episodes,
        labels,
        config,
        [],
        # a generator that takes an env (locomotion-mix: --set env=HalfCheetah-v5) made it there
        {"description": entry.description, "env": getattr(conf, "env", None) or entry.env},
        log,
    )


def _reusable(
    store: Store, name: str, config: dict[str, Any], parents: list[Parent], force: bool, log: Log
) -> Artifact | None:
    """The latest version when it was made from the same source, config and didi version."""
    if force or not store.versions("dataset", name):
        return None
    latest = store.resolve(f"dataset/{name}")
    m = latest.manifest
    if m.config != config or m.parents != parents or m.didi_version != __version__:
        return None
    latest.verify()
    log(
        f"{latest.ref} already holds this dataset (same source, config and didi version); "
        "--force makes a new version"
    )
    return latest


def _publish(
    store: Store,
    name: str,
    episodes: Episodes,
    labels: EvalLabels | None,
    config: dict[str, Any],
    parents: list[Parent],
    info: dict[str, Any],
    log: Log,
) -> Fetched:
    metrics, stats = summarize(episodes, labels, info.get("env"))
    with store.draft("dataset", name) as draft:
        write_episodes(draft.dir / DATA_FILE, episodes, labels)
        draft.config = config
        draft.parents = parents
        draft.metrics = metrics
        draft.info = {**info, **stats}
    assert draft.artifact is not None
    log(
        f"published {draft.artifact.ref}: {int(metrics['episodes'])} episodes, "
        f"{int(metrics['transitions'])} transitions"
    )
    return Fetched(draft.artifact, reused=False)
