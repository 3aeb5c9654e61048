"""Importers from the formats people have on disk into canonical Episodes.

- D4RL-layout HDF5 (observations, actions, rewards, terminals, timeouts at the root)
- Minari dataset directories (data/main_data.hdf5 with episode_<i> groups)
- Diffusion-Policy zarr stores (data/state|obs, data/action, meta/episode_ends), as a
  directory or a zip archive

Rewards may be absent in the source (zarr); the importer then says so and the caller
derives them from the simulator or stores zeros.
"""

from __future__ import annotations

import tempfile
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from didi_cli.data.episodes import (
    Episodes,
    first_line,
    from_episode_list,
    open_h5,
    validate,
)
from didi_cli.errors import DataError, UsageError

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
    with open_h5(path) as f:
        missing = [k for k in ("observations", "actions", "rewards", "terminals") if k not in f]
        if missing:
            raise DataError(
                f"{path} lacks the key(s) {', '.join(missing)}",
                hint="a D4RL file holds observations, actions, rewards, terminals (and timeouts)",
            )
        try:
            obs = np.asarray(f["observations"][()], dtype=np.float32)
            act = np.asarray(f["actions"][()], dtype=np.float32)
            rew = np.asarray(f["rewards"][()], dtype=np.float32).reshape(-1)
            term = np.asarray(f["terminals"][()], dtype=bool).reshape(-1)
            if "timeouts" in f:
                tout = np.asarray(f["timeouts"][()], dtype=bool).reshape(-1)
            else:
                tout = np.zeros_like(term)
                notes["timeouts"] = "absent in the source; episodes end at terminals only"
        except OSError as exc:
            raise DataError(
                f"{path} could not be read ({first_line(exc)})",
                hint="the file is truncated or corrupt: download it again",
            ) from None
    n = obs.shape[0]
    if n == 0:
        raise DataError(
            f"{path} holds no transitions", hint="check that the file is the dataset you meant"
        )
    if len(tout) == n and len(term) == n and not (term[-1] or tout[-1]):
        tout = tout.copy()
        tout[-1] = True  # D4RL files often stop mid-episode: close the trailing one
        notes["trailing_episode"] = "the last episode was unterminated; closed as a timeout"
    episodes = Episodes(
        observations=obs.reshape(n, -1),
        actions=act.reshape(act.shape[0], -1) if act.ndim > 1 else act.reshape(-1, 1),
        rewards=rew,
        terminals=term,
        timeouts=tout,
    )
    validate(episodes, source=str(path))
    return Imported(episodes=episodes, has_rewards=True, notes=notes)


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
    with open_h5(file) as f:
        keys = sorted(
            (k for k in f if k.startswith("episode_")), key=lambda k: int(k.split("_")[1])
        )
        if not keys:
            raise DataError(f"{file} holds no episode_<i> groups", hint="is this a Minari dataset?")
        for key in keys:
            group = f[key]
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
            obs = np.asarray(group["observations"][()], dtype=np.float32)
            act = np.asarray(group["actions"][()], dtype=np.float32)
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
            rew = np.asarray(group["rewards"][()], dtype=np.float32).reshape(-1)
            done = np.asarray(group["terminations"][()], dtype=bool).reshape(-1)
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
    return Imported(episodes=episodes, has_rewards=True, notes={"minari_file": str(file)})


# ---- zarr (Diffusion Policy) -----------------------------------------------------------
def _find_zarr_root(path: Path) -> Path | None:
    """The group that holds data/ and meta/episode_ends, at or below ``path``."""
    for marker in (".zgroup", "zarr.json"):
        for found in sorted(path.rglob(marker), key=lambda p: len(p.parts)):
            root = found.parent
            if (root / "meta" / "episode_ends").exists() and (root / "data").is_dir():
                return root
    return None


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
            with zipfile.ZipFile(path) as archive:
                names = [n for n in archive.namelist() if "/img/" not in n]  # images are not needed
                archive.extractall(tmp, members=names)
        except (zipfile.BadZipFile, OSError, EOFError) as exc:
            raise DataError(
                f"{path} is a damaged zip archive ({exc})", hint="download it again"
            ) from None
        base = Path(tmp) / member if member and (Path(tmp) / member).is_dir() else Path(tmp)
        found = _find_zarr_root(base)
        if found is None:
            raise DataError(
                f"{path} holds no Diffusion-Policy zarr store", hint="check the archive"
            )
        yield found


def import_zarr(path: Path, *, member: str | None = None) -> Imported:
    import zarr

    with _zarr_dir(path, member) as root:
        try:
            group: Any = zarr.open_group(str(root), mode="r")
            data = group["data"]
            obs_key = next((k for k in ("state", "obs", "observations") if k in data), None)
            act_key = next((k for k in ("action", "actions") if k in data), None)
            if obs_key is None or act_key is None:
                raise DataError(
                    f"{root} lacks data/state (or data/obs) and data/action",
                    hint="a Diffusion-Policy low-dim store holds data/state, data/action "
                    "and meta/episode_ends",
                )
            obs = np.asarray(data[obs_key][:], dtype=np.float32)
            act = np.asarray(data[act_key][:], dtype=np.float32)
            rew_key = next((k for k in ("reward", "rewards") if k in data), None)
            rew = np.asarray(data[rew_key][:], dtype=np.float32).reshape(-1) if rew_key else None
            ends = np.asarray(group["meta"]["episode_ends"][:], dtype=np.int64)
        except DataError:
            raise
        except Exception as exc:  # zarr and numcodecs raise many types for damaged chunks
            raise DataError(
                f"{root} could not be read ({type(exc).__name__}: {first_line(exc)})",
                hint="the store is damaged: fetch it again",
            ) from None
    n = obs.shape[0]
    if act.shape[0] != n:
        raise DataError(
            f"{root}: data/{act_key} has {act.shape[0]} rows but data/{obs_key} has {n}",
            hint="every array needs one row per transition",
        )
    if ends.size == 0 or np.any(np.diff(np.concatenate([[0], ends])) <= 0) or ends[-1] != n:
        raise DataError(
            f"{root}: meta/episode_ends must increase up to {n} (empty or overlapping episodes)",
            hint="each episode needs at least one step and the last must end at the last row",
        )
    starts = np.concatenate([[0], ends[:-1]])
    slices = [slice(int(s), int(e)) for s, e in zip(starts, ends, strict=True)]
    episodes = from_episode_list(
        [obs[s] for s in slices],
        [act[s] for s in slices],
        [rew[s] for s in slices] if rew is not None else None,
        source=str(root),
    )
    return Imported(
        episodes=episodes, has_rewards=rew is not None, notes={"observation_key": obs_key}
    )
