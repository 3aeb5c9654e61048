"""``didi fetch-data``: get a dataset (generate, download or import) and publish it."""

from __future__ import annotations

import hashlib
import re
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

from didi_cli import config as cfg
from didi_cli.data.download import Progress, download, hub_snapshot
from didi_cli.data.episodes import Episodes, EvalLabels, write_episodes
from didi_cli.data.importers import FORMATS, Imported, import_path
from didi_cli.data.lerobot import HUB_ENVS, HUB_PATTERNS, is_lerobot
from didi_cli.data.minari import minari_root
from didi_cli.data.registry import DatasetEntry, load_registry
from didi_cli.data.stats import summarize
from didi_cli.errors import DataError, IntegrityError, UsageError, first_line
from didi_cli.store import Artifact, Parent, Store, check_name, sha256_file, sha256_tree
from didi_cli.version import __version__

__all__ = ["Fetched", "ImportConfig", "artifact_name", "fetch", "minari_root"]
DATA_FILE = "data.h5"
# where the data came from and what the source says of itself: in the manifest, not said
_QUIET_NOTES = (
    "minari_file",
    "minari_backend",
    "minari_dataset_id",
    "minari_env_id",
    "observation_key",
    "lerobot_version",
    "ref_min_score",
    "ref_max_score",
)
Log = Callable[[str], None]
_HUB_ID = re.compile(r"[A-Za-z0-9][\w.-]*/[A-Za-z0-9][\w.-]*")  # OWNER/NAME on the Hub


class ImportConfig(cfg.Config):
    """Options of an import or download (``--set`` keys)."""

    format: str | None = Field(
        default=None,
        description="d4rl, minari, zarr or lerobot (default: detected from the file)",
    )
    env: str | None = Field(default=None, description="the simulator the data comes from")
    member: str | None = Field(
        default=None, description="zarr: the store's folder inside a directory or archive"
    )
    revision: str | None = Field(
        default=None, description="Hub datasets: the branch, tag or commit (default: main)"
    )


@dataclass(frozen=True)
class Fetched:
    artifact: Artifact
    reused: bool


def artifact_name(name: str) -> str:
    """Minari ids (mujoco/halfcheetah/medium-v0) and Hub ids (lerobot/pusht) become one
    store name (mujoco-halfcheetah-medium-v0, lerobot-pusht)."""
    return check_name(name.strip("/").replace("/", "-"))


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
    download_copy: bool = False,
    log: Log = lambda _: None,
    download_progress: Progress | None = None,
    episode_progress: Callable[[int, int], None] | None = None,
) -> Fetched:
    """Generates, downloads or imports dataset ``name`` and publishes ``dataset/<name>``.

    A name that is not in the registry may be a Minari id found in the Minari root, or a
    Hugging Face Hub dataset id (``OWNER/NAME``, a LeRobot dataset) to download. A
    dataset with a copy inside didi (``bundled``) imports that copy, offline, unless
    ``from_path`` or ``download_copy`` asks for another.
    """
    entry = load_registry().get(name)
    artifact_name(name)  # a name that cannot be stored is refused before any download
    if fmt is not None and fmt not in FORMATS:
        raise UsageError(f"unknown format '{fmt}'", hint=f"use one of: {', '.join(FORMATS)}")
    if download_copy and (
        entry is None
        or entry.url is None
        or entry.hub_id is not None
        or entry.minari_id is not None
        or from_path is not None
    ):  # Hub: always downloaded (its commit is its checksum); Minari: from the Minari root
        raise UsageError(
            f"--download fetches a listed dataset from its url; '{name}' has none to use here",
            hint="leave --download out (or --from out)",
        )
    hub = entry.hub_id if entry is not None and from_path is None else None  # to download
    if entry is None and from_path is None:
        from_path, hub = _unlisted(name, fmt)
    if entry is not None and entry.minari_id is not None and from_path is None:
        from_path = _minari_copy(entry.minari_id)
    if entry is not None and entry.format == "generated" and from_path is None:
        return _generate(store, entry, seed, config_file, sets, force, log, episode_progress)
    if seed is not None and (entry is None or entry.format != "generated"):
        log(f"note: --seed has no effect on '{name}' (it is not generated)")
    preset = {
        "format": entry.format if entry else "lerobot" if hub else None,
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
    if conf.revision is not None and hub is None:
        log(f"note: revision has no effect on '{name}' (it is not a Hub dataset)")
    bundled = entry.bundled_path if entry is not None and not download_copy else None
    if hub is not None:
        parent, imported = _import_hub(hub, conf, log)
    elif from_path is not None:
        parent, imported = _import_local(from_path, entry, conf)
    elif bundled is not None:
        log(f"importing the copy that ships with didi (--download fetches {entry.url})")  # type: ignore[union-attr]
        imported = import_path(bundled, "d4rl")
        ref = f"didi_cli/data/bundled/{bundled.name}"  # the same on every machine
        parent = Parent(ref=ref, sha256=sha256_file(bundled), role="source")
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
    env_id = conf.env or _source_env(imported, hub or name)
    if env_id is not None:
        from didi_cli.data.kitchen import kitchen_layout

        imported = kitchen_layout(imported, env_id)  # D4RL's kitchen files lack velocities
    for key, note in imported.notes.items():
        if key not in _QUIET_NOTES:  # what the import changed or assumed is said out loud
            log(f"note: {key.replace('_', ' ')}: {note}")
    # the resolved format: detected or named, the same source makes the same config
    config = {"source": parent.ref, **conf.model_dump(mode="json"), "format": imported.format}
    existing = _reusable(store, artifact_name(name), config, [parent], force, log)
    if existing is not None:
        return Fetched(existing, reused=True)
    episodes = _with_rewards(imported, env_id, log)
    return _publish(
        store,
        artifact_name(name),
        episodes,
        None,
        config,
        [parent],
        {
            "description": entry.description if entry else f"imported from {parent.ref}",
            "env": env_id,
            "source_format": imported.format,
            "notes": imported.notes,
        },
        log,
    )


def _unlisted(name: str, fmt: str | None) -> tuple[Path | None, str | None]:
    """(a local Minari copy, a Hub id) for a name the registry does not hold."""
    if "/" in name and ((minari_root() / name).is_dir() or fmt == "minari" or name.count("/") > 1):
        return _minari_copy(name), None
    if _HUB_ID.fullmatch(name) and fmt in (None, "lerobot"):
        return None, name
    raise UsageError(
        f"unknown dataset '{name}'",
        hint="see `didi fetch-data --list`, or import a local copy with --from PATH",
    )


def _minari_copy(minari_id: str) -> Path:
    """Where ``minari download`` put dataset ``minari_id``."""
    path = minari_root() / minari_id
    if not path.is_dir():
        raise DataError(
            f"Minari dataset '{minari_id}' is not in {minari_root()}",
            hint=f"run `minari download {minari_id}` (or set MINARI_DATASETS_PATH to where it "
            "is), then this command again",
        )
    return path


def _import_hub(repo_id: str, conf: ImportConfig, log: Log) -> tuple[Parent, Imported]:
    """A LeRobot dataset from the Hub: its meta/ and data/ (never the videos)."""
    hint = (
        f"check the connection, or download its meta/ and data/ elsewhere (`hf download "
        f"{repo_id} --repo-type dataset --include 'meta/*' 'data/*' --local-dir DIR`) "
        f"and run `didi fetch-data {repo_id} --from DIR`"
    )
    log(f"fetching {repo_id} from the Hugging Face Hub (meta/ and data/ only)")
    snapshot = hub_snapshot(repo_id, revision=conf.revision, patterns=HUB_PATTERNS, from_hint=hint)
    if not is_lerobot(snapshot.path):
        raise DataError(
            f"the Hub dataset {repo_id} has no meta/info.json: it is not a LeRobot dataset",
            hint="didi fetches LeRobot datasets from the Hub; import others with --from PATH",
        )
    imported = import_path(snapshot.path, "lerobot")
    ref = f"hf://datasets/{repo_id}@{snapshot.commit}"
    return Parent(ref=ref, sha256=_digest(snapshot.path, "lerobot"), role="source"), imported


def _digest(path: Path, fmt: str) -> str:
    """sha256_tree of what the import read: of a LeRobot directory, meta/ and data/ only
    (its videos can be gigabytes that didi never opens)."""
    if fmt != "lerobot" or not path.is_dir():
        return sha256_tree(path)
    digest = hashlib.sha256()
    files = sorted(p for part in ("meta", "data") for p in (path / part).rglob("*") if p.is_file())
    for file in files:
        digest.update(file.relative_to(path).as_posix().encode() + b"\0")
        digest.update(sha256_file(file).encode())
    return digest.hexdigest()


def _source_env(imported: Imported, name: str) -> str | None:
    """The simulator the source names (Minari's env_spec, a known Hub dataset's) when
    didi can build it and the data fits it; else None, with a note that says why."""
    candidate = imported.env or HUB_ENVS.get(name)
    if candidate is None:
        return None
    from didi_cli.envs.kitchen import KITCHEN_ID, is_kitchen

    if is_kitchen(candidate):  # Gymnasium Robotics' FrankaKitchen-v1, flat as didi runs it
        candidate = KITCHEN_ID
    misfit = _env_misfit(candidate, imported.episodes)
    if misfit is None:
        imported.notes["env"] = f"{candidate} (named by the source)"
        return candidate
    imported.notes["env"] = (
        f"the source names {candidate}, but {misfit}; stored without an env (rollouts need --env)"
    )
    return None


def _env_misfit(env_id: str, episodes: Episodes) -> str | None:
    """Why ``env_id`` cannot run this data here, or None when it can."""
    from didi_cli.envs import make, simulable

    if not simulable(env_id):
        return "didi cannot build it here (not a Gymnasium id it knows, or not installed)"
    try:
        env = make(env_id)
    except Exception as exc:  # an env's constructor may raise anything
        return f"it cannot be built here ({type(exc).__name__}: {first_line(exc)})"
    try:
        spaces = {"observations": env.observation_space, "actions": env.action_space}
        data = {"observations": episodes.obs_dim, "actions": episodes.act_dim}
        for key, space in spaces.items():
            shape = getattr(space, "shape", None)
            width = int(np.prod(shape)) if shape else None
            if width != data[key]:
                return f"the env's {key} have {width} columns, the data's {data[key]}"
    finally:
        env.close()
    return None


def _import_local(
    path: Path, entry: DatasetEntry | None, conf: ImportConfig
) -> tuple[Parent, Imported]:
    path = path.expanduser()
    imported = import_path(path, conf.format, member=conf.member)
    digest = _digest(path, imported.format)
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
    episodes, labels, *report = generate(conf, progress)
    # a generator may say how it went (kitchen-mix: its first-try success per subtask)
    info = {"description": entry.description, "env": getattr(conf, "env", None) or entry.env}
    if report:
        info["generator"] = report[0]
        log(f"note: {report[0]}")
    return _publish(store, artifact_name(entry.name), episodes, labels, config, [], info, log)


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


def _source_scores(episodes: Episodes, notes: dict[str, Any]) -> dict[str, float]:
    """Normalised scores from the source's own reference returns (Minari's ref_min_score
    and ref_max_score), scaled as D4RL's: 0 is the random policy, 100 the expert."""
    low, high = notes.get("ref_min_score"), notes.get("ref_max_score")
    if not (isinstance(low, float) and isinstance(high, float) and high > low):
        return {}
    returns = np.add.reduceat(episodes.rewards.astype(np.float64), episodes.episode_starts)
    score = 100.0 * (returns - low) / (high - low)
    return {
        "normalized_score_mean": round(float(score.mean()), 4),
        "normalized_score_median": round(float(np.median(score)), 4),
    }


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
    if "normalized_score_mean" not in metrics:
        metrics.update(_source_scores(episodes, info.get("notes") or {}))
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
