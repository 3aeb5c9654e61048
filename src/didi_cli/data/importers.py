"""Importers from the formats people have on disk into canonical Episodes.

- D4RL-layout HDF5 (observations, actions, terminals, timeouts and usually rewards at the
  root)
- Minari dataset directories, HDF5 or Arrow backend (see ``didi_cli.data.minari``)
- LeRobot dataset directories, format v2.x or v3.0 (see ``didi_cli.data.lerobot``)
- Diffusion-Policy zarr stores (data/state|obs, data/action, meta/episode_ends), as a
  directory or a zip archive

Rewards may be absent in the source (zarr, some D4RL files and LeRobot datasets); the
importer then says so and the caller derives them from the simulator or stores zeros.
"""

from __future__ import annotations

import logging
import shutil
import tempfile
import zipfile
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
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
from didi_cli.data.imported import Imported, flat_rows
from didi_cli.data.lerobot import import_lerobot, is_lerobot
from didi_cli.data.minari import import_minari, is_minari
from didi_cli.data.sniff import is_hdf5, is_npz, not_format, require_hdf5
from didi_cli.errors import DataError, UsageError, first_line

__all__ = [
    "FORMATS",
    "Imported",
    "detect_format",
    "flat_rows",
    "import_d4rl",
    "import_lerobot",
    "import_minari",
    "import_path",
    "import_zarr",
]
FORMATS = ("d4rl", "minari", "zarr", "lerobot")


def detect_format(path: Path) -> str:
    """Guesses the format of a local copy from its structure and bytes, not its name."""
    _exists(path)
    if path.is_dir():
        if is_lerobot(path):
            return "lerobot"
        if is_minari(path):
            return "minari"
        if _find_zarr_root(path) is not None:
            return "zarr"
        raise DataError(
            f"{path} is none of: a LeRobot dataset (meta/info.json), a Minari dataset "
            "(data/metadata.json) or a zarr store",
            hint="point --from at the dataset's own directory, or name it with --format",
        )
    if not is_hdf5(path) and zipfile.is_zipfile(path):
        if is_npz(path):
            raise not_format(path, "a format didi imports")
        return "zarr"
    require_hdf5(path)
    with open_h5(path) as f:
        return "minari" if any(k.startswith("episode_") for k in f) else "d4rl"


def import_path(path: Path, fmt: str | None = None, *, member: str | None = None) -> Imported:
    """Reads ``path`` in format ``fmt`` (detected when None)."""
    _exists(path)
    fmt = fmt or detect_format(path)
    if fmt == "d4rl":
        imported = import_d4rl(path)
    elif fmt == "minari":
        imported = import_minari(path)
    elif fmt == "zarr":
        imported = import_zarr(path, member=member)
    elif fmt == "lerobot":
        imported = import_lerobot(path)
    else:
        raise UsageError(f"unknown format '{fmt}'", hint=f"use one of: {', '.join(FORMATS)}")
    imported.format = fmt
    return imported


def _exists(path: Path) -> None:
    if not path.exists():
        raise DataError(f"file not found: {path}", hint="check the --from path")


# ---- D4RL ------------------------------------------------------------------------------
def import_d4rl(path: Path) -> Imported:
    """A D4RL-layout HDF5 file. Without 'rewards' it imports as reward-less data."""
    if path.is_dir():
        raise DataError(
            f"{path} is a directory, not a D4RL HDF5 file",
            hint="pass the .hdf5 file, or leave --format out to detect the directory's format",
        )
    require_hdf5(path)
    notes: dict[str, Any] = {}
    source = str(path)
    with open_h5(path) as f:
        missing = [k for k in ("observations", "actions", "terminals") if k not in f]
        if missing:
            raise DataError(
                f"{path} lacks the key(s) {', '.join(missing)}",
                hint="a D4RL file holds observations, actions, terminals, timeouts, rewards",
            )
        obs = flat_rows(read_h5_array(f, "observations", source=source), "observations", notes)
        act = flat_rows(read_h5_array(f, "actions", source=source), "actions", notes)
        has_rewards = "rewards" in f
        rew = (
            read_h5_array(f, "rewards", source=source).astype(np.float32).reshape(-1)
            if has_rewards
            else np.zeros(obs.shape[0], dtype=np.float32)
        )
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
    return Imported(episodes=episodes, has_rewards=has_rewards, notes=notes, format="d4rl")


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
        raise not_format(path, "a zarr directory or zip archive")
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
    return Imported(episodes=episodes, has_rewards=rew is not None, notes=notes, format="zarr")
