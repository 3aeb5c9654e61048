"""Importers from the formats people have on disk into canonical Episodes.

- D4RL-layout HDF5 (observations, actions, rewards, terminals, timeouts at the root)
- Minari dataset directories (data/main_data.hdf5 with episode_<i> groups)
- Diffusion-Policy zarr stores (data/state|obs, data/action, meta/episode_ends), as a
  directory or a zip archive

Rewards may be absent in the source (zarr); the importer then says so and the caller
derives them from the simulator or stores zeros.
"""

from __future__ import annotations

import logging
import shutil
import tempfile
import zipfile
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from didi_cli.data.episodes import (
    Episodes,
    available_memory,
    check_array,
    from_episode_list,
    open_h5,
    read_h5_array,
    validate,
)
from didi_cli.errors import DataError, UsageError, first_line

FORMATS = ("d4rl", "minari", "zarr")


@dataclass
class Imported:
    episodes: Episodes
    has_rewards: bool
    notes: dict[str, Any] = field(default_factory=dict)


def detect_format(path: Path) -> str:
    """Guesses the format of a local copy from its structure, not its name."""
    if not path.exists():
        raise DataError(f"file not found: {path}", hint="check the --from path")
    if path.is_dir():
        if _find_zarr_root(path) is not None:
            return "zarr"
        if _find_minari_file(path) is not None:
            return "minari"
        raise DataError(
            f"{path} is neither a zarr store nor a Minari dataset directory",
            hint="point --from at the store or dataset directory, or name it with --format",
        )
    if zipfile.is_zipfile(path):
        return "zarr"
    with open_h5(path) as f:
        return "minari" if any(k.startswith("episode_") for k in f) else "d4rl"


def import_path(path: Path, fmt: str | None = None, *, member: str | None = None) -> Imported:
    fmt = fmt or detect_format(path)
    if fmt == "d4rl":
        return import_d4rl(path)
    if fmt == "minari":
        return import_minari(path)
    if fmt == "zarr":
        return import_zarr(path, member=member)
    raise UsageError(f"unknown format '{fmt}'", hint=f"use one of: {', '.join(FORMATS)}")


# ---- D4RL ------------------------------------------------------------------------------
def import_d4rl(path: Path) -> Imported:
    notes: dict[str, Any] = {}
    source = str(path)
    with open_h5(path) as f:
        missing = [k for k in ("observations", "actions", "rewards", "terminals") if k not in f]
        if missing:
            raise DataError(
                f"{path} lacks the key(s) {', '.join(missing)}",
                hint="a D4RL file holds observations, actions, rewards, terminals (and timeouts)",
            )
        obs = flat_rows(read_h5_array(f, "observations", source=source), "observations", notes)
        act = flat_rows(read_h5_array(f, "actions", source=source), "actions", notes)
        rew = read_h5_array(f, "rewards", source=source).astype(np.float32).reshape(-1)
        term = read_h5_array(f, "terminals", source=source).astype(bool).reshape(-1)
        if "timeouts" in f:
            tout = read_h5_array(f, "timeouts", source=source).astype(bool).reshape(-1)
        else:
            tout = np.zeros_like(term)
            notes["timeouts"] = "absent in the source; episodes end at terminals only"
    n = obs.shape[0]
    if n == 0:
        raise DataError(
            f"{path} holds no transitions", hint="check that the file is the dataset you meant"
        )
    if len(tout) == n and len(term) == n and not (term[-1] or tout[-1]):
        tout = tout.copy()
        tout[-1] = True  # D4RL files often stop mid-episode: close the trailing one
        notes["trailing_episode"] = "the last episode was unterminated; closed as a timeout"
    episodes = Episodes(observations=obs, actions=act, rewards=rew, terminals=term, timeouts=tout)
    validate(episodes, source=source)
    return Imported(episodes=episodes, has_rewards=True, notes=notes)


def flat_rows(array: np.ndarray, name: str, notes: dict[str, Any]) -> np.ndarray:
    """(N, D) float32 rows; an array of more dimensions per step is flattened, and the
    import says so (the layout of each row is then the user's to know)."""
    array = np.asarray(array, dtype=np.float32)
    if array.ndim == 1:
        return array.reshape(-1, 1)
    if array.ndim > 2:
        flat = array.reshape(array.shape[0], -1)
        notes[f"{name}_flattened"] = (
            f"stored as {tuple(array.shape[1:])} per step; flattened to {flat.shape[1]} columns"
        )
        return flat
    return array


# ---- Minari ----------------------------------------------------------------------------
def _find_minari_file(path: Path) -> Path | None:
    for candidate in (path / "data" / "main_data.hdf5", path / "main_data.hdf5"):
        if candidate.is_file():
            return candidate
    return None


def import_minari(path: Path) -> Imported:
    file = path if path.is_file() else _find_minari_file(path)
    if file is None:
        raise DataError(
            f"{path} holds no Minari data (data/main_data.hdf5)", hint="check the --from path"
        )
    observations, actions, rewards, terminated = [], [], [], []
    notes: dict[str, Any] = {"minari_file": str(file)}
    with open_h5(file) as f:
        numbered = {}
        for k in f:
            if k.startswith("episode_"):
                index = k.removeprefix("episode_")
                if not index.isdigit():
                    raise DataError(
                        f"{file}: '{k}' is not an episode_<number> group",
                        hint="the Minari file is damaged: download it again",
                    )
                numbered[int(index)] = k
        keys = [numbered[i] for i in sorted(numbered)]
        if not keys:
            raise DataError(f"{file} holds no episode_<i> groups", hint="is this a Minari dataset?")
        for key in keys:
            group = f[key]
            if not hasattr(group, "keys"):
                raise DataError(f"{file}: {key} is not a group", hint="the Minari file is damaged")
            for needed in ("observations", "actions", "rewards", "terminations", "truncations"):
                if needed not in group:
                    raise DataError(
                        f"{file}: {key} lacks '{needed}'", hint="the Minari file is incomplete"
                    )
            if not hasattr(group["observations"], "shape"):
                raise DataError(
                    f"{file}: {key} has dictionary observations",
                    hint="didi needs flat array observations; flatten them first",
                )
            where = f"{file}: {key}"
            obs = read_h5_array(group, "observations", source=where)
            act = read_h5_array(group, "actions", source=where)
            obs, act = flat_rows(obs, "observations", notes), flat_rows(act, "actions", notes)
            steps = act.shape[0]
            if steps == 0:
                raise DataError(
                    f"{file}: {key} is empty", hint="remove empty episodes from the source"
                )
            if obs.shape[0] == steps + 1:
                obs = obs[:-1]  # Minari stores the final observation too
            elif obs.shape[0] != steps:
                raise DataError(
                    f"{file}: {key} has {obs.shape[0]} observations for {steps} actions",
                    hint="Minari episodes hold T+1 observations for T actions",
                )
            rew = read_h5_array(group, "rewards", source=where).astype(np.float32).reshape(-1)
            done = read_h5_array(group, "terminations", source=where).astype(bool).reshape(-1)
            if rew.shape[0] != steps or done.shape[0] != steps:
                raise DataError(
                    f"{file}: {key} has mismatched lengths (actions {steps}, "
                    f"rewards {rew.shape[0]}, terminations {done.shape[0]})",
                    hint="every per-step array needs one row per action",
                )
            observations.append(obs)
            actions.append(act)
            rewards.append(rew)
            terminated.append(bool(done[-1]))
    episodes = from_episode_list(observations, actions, rewards, terminated, source=str(file))
    return Imported(episodes=episodes, has_rewards=True, notes=notes)


# ---- zarr (Diffusion Policy) -----------------------------------------------------------
def _find_zarr_root(path: Path) -> Path | None:
    """The group that holds data/ and meta/episode_ends, at or below ``path``."""
    for marker in (".zgroup", "zarr.json"):
        for found in sorted(path.rglob(marker), key=lambda p: len(p.parts)):
            root = found.parent
            if (root / "meta" / "episode_ends").exists() and (root / "data").is_dir():
                return root
    return None


ZIP_MAX_RATIO = 100  # a member larger than ZIP_SMALL may expand at most this many times
ZIP_SMALL = 1 << 20


@contextmanager
def _zarr_dir(path: Path, member: str | None) -> Iterator[Path]:
    if path.is_dir():
        root = (path / member) if member and (path / member).is_dir() else path
        found = _find_zarr_root(root)
        if found is None:
            raise DataError(
                f"{path} is not a Diffusion-Policy zarr store", hint="check the --from path"
            )
        yield found
        return
    if not zipfile.is_zipfile(path):
        raise DataError(
            f"{path} is neither a zarr directory nor a zip archive", hint="check the --from path"
        )
    with tempfile.TemporaryDirectory(prefix="didi-zarr-") as tmp:
        try:
            _extract(path, Path(tmp))
        except (zipfile.BadZipFile, EOFError, zlib.error, NotImplementedError) as exc:
            raise DataError(
                f"{path} is a damaged zip archive ({first_line(exc)})", hint="download it again"
            ) from None
        base = Path(tmp) / member if member and (Path(tmp) / member).is_dir() else Path(tmp)
        found = _find_zarr_root(base)
        if found is None:
            raise DataError(
                f"{path} holds no Diffusion-Policy zarr store", hint="check the archive"
            )
        yield found


def _extract(path: Path, target: Path) -> None:
    """Extracts the archive's non-image members one by one, refusing (before writing it) a
    member that would expand implausibly or an archive larger than the free space."""
    free = shutil.disk_usage(target).free
    total = 0
    with zipfile.ZipFile(path) as archive:
        for info in archive.infolist():
            if info.is_dir() or "/img/" in info.filename:  # images are not needed
                continue
            parts = Path(info.filename).parts
            if Path(info.filename).is_absolute() or ".." in parts:
                raise DataError(
                    f"{path}: member '{info.filename}' points outside the archive",
                    hint="the archive is damaged or hostile: get it from its source",
                )
            limit = max(ZIP_MAX_RATIO * info.compress_size, ZIP_SMALL)
            if info.file_size > limit:
                raise DataError(
                    f"{path}: member '{info.filename}' declares {info.file_size / 1e6:.1f} MB "
                    f"from {info.compress_size / 1e6:.3f} MB compressed (more than "
                    f"{ZIP_MAX_RATIO}x)",
                    hint="the archive is damaged or a zip bomb: get it from its source",
                )
            total += info.file_size
            if total > free:
                raise DataError(
                    f"{path} expands to more than the {free / 1e9:.1f} GB free in {target}",
                    hint="free some space, or extract it yourself and pass the directory",
                )
            out = target.joinpath(*parts)
            out.parent.mkdir(parents=True, exist_ok=True)
            written = 0
            with archive.open(info) as src, out.open("wb") as dst:
                while block := src.read(ZIP_SMALL):
                    written += len(block)
                    if written > info.file_size:  # zipfile stops at the size; be sure of it
                        raise DataError(
                            f"{path}: member '{info.filename}' is larger than it declares",
                            hint="the archive is damaged: get it from its source",
                        )
                    dst.write(block)


def _read_zarr(
    array: Any, name: str, source: str, notes: dict[str, Any], *, required: bool = True
) -> np.ndarray:
    """A zarr array read whole, one block of chunk rows at a time, after checking that it
    fits in memory and that every chunk is stored: a missing chunk reads as the fill value,
    so in states, actions and episode ends it is damage. Rewards (``required=False``) may
    hold whole chunks of zeros, which zarr 3 does not write; the import notes them."""
    if not all(hasattr(array, a) for a in ("shape", "dtype", "chunks", "nchunks")):
        raise DataError(f"{source}: '{name}' is not an array", hint="the store is damaged")
    check_array(
        tuple(array.shape),
        np.dtype(array.dtype),
        name=name,
        source=source,
        memory=available_memory(),
    )
    stored, expected = array.nchunks_initialized, array.nchunks
    if array.size and stored < expected:
        if not required:  # zarr 3 leaves out chunks equal to the fill value by default
            notes[f"{name}_chunks"] = (
                f"{expected - stored} of {expected} chunks absent, read as {array.fill_value}"
            )
        else:
            raise DataError(
                f"{source}: '{name}' is missing {expected - stored} of its {expected} chunks",
                hint="the store is damaged: fetch it again (a store written with zarr's "
                "write_empty_chunks=False must be rewritten with it True)",
            )
    step = max(1, int(array.chunks[0]))  # a scalar was refused by check_array
    blocks = []
    for begin in range(0, max(int(array.shape[0]), 1), step):
        try:
            blocks.append(np.asarray(array[begin : begin + step]))
        except Exception as exc:  # zarr and numcodecs raise many types for damaged chunks
            raise DataError(
                f"{source}: '{name}' rows {begin}-{begin + step - 1} could not be read "
                f"({type(exc).__name__}: {first_line(exc)})",
                hint="the store is damaged: fetch it again",
            ) from None
    return np.concatenate(blocks) if len(blocks) > 1 else blocks[0]


def import_zarr(path: Path, *, member: str | None = None) -> Imported:
    import zarr

    source = str(path)
    notes: dict[str, Any] = {}
    # zarr reads chunks in asyncio tasks; one that fails after another already did is
    # logged at exit as "Task exception was never retrieved" (hundreds of lines)
    logging.getLogger("asyncio").setLevel(logging.CRITICAL)
    with _zarr_dir(path, member) as root:
        try:
            group: Any = zarr.open_group(str(root), mode="r")
            data = group["data"]
            obs_key = next((k for k in ("state", "obs", "observations") if k in data), None)
            act_key = next((k for k in ("action", "actions") if k in data), None)
            rew_key = next((k for k in ("reward", "rewards") if k in data), None)
            ends_array = group["meta"]["episode_ends"]
        except Exception as exc:  # zarr raises many types for damaged metadata
            raise DataError(
                f"{source} could not be read ({type(exc).__name__}: {first_line(exc)})",
                hint="the store is damaged: fetch it again",
            ) from None
        if obs_key is None or act_key is None:
            raise DataError(
                f"{source} lacks data/state (or data/obs) and data/action",
                hint="a Diffusion-Policy low-dim store holds data/state, data/action "
                "and meta/episode_ends",
            )
        obs = _read_zarr(data[obs_key], f"data/{obs_key}", source, notes)
        act = _read_zarr(data[act_key], f"data/{act_key}", source, notes)
        obs, act = flat_rows(obs, "observations", notes), flat_rows(act, "actions", notes)
        rew = (
            _read_zarr(data[rew_key], f"data/{rew_key}", source, notes, required=False)
            .astype(np.float32)
            .reshape(-1)
            if rew_key
            else None
        )
        ends = _read_zarr(ends_array, "meta/episode_ends", source, notes)
        ends = ends.astype(np.int64).reshape(-1)
    n = obs.shape[0]
    if act.shape[0] != n:
        raise DataError(
            f"{source}: data/{act_key} has {act.shape[0]} rows but data/{obs_key} has {n}",
            hint="every array needs one row per transition",
        )
    if ends.size == 0 or np.any(np.diff(np.concatenate([[0], ends])) <= 0) or ends[-1] != n:
        raise DataError(
            f"{source}: meta/episode_ends must increase up to {n} (empty or overlapping episodes)",
            hint="each episode needs at least one step and the last must end at the last row",
        )
    starts = np.concatenate([[0], ends[:-1]])
    slices = [slice(int(s), int(e)) for s, e in zip(starts, ends, strict=True)]
    episodes = from_episode_list(
        [obs[s] for s in slices],
        [act[s] for s in slices],
        [rew[s] for s in slices] if rew is not None else None,
        source=source,
    )
    notes["observation_key"] = obs_key
    return Imported(episodes=episodes, has_rewards=rew is not None, notes=notes)
