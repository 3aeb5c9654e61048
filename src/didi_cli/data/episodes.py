"""The canonical flat-episode layout shared by every dataset in didi.

Arrays are D4RL-compatible: one row per transition, episodes end where
``terminals | timeouts``. Evaluation-only labels (such as the scripted strategy of a
generated transition) live in a separate ``EvalLabels`` object and a separate HDF5 group
(``infos/``); :func:`read_episodes`, which training uses, never opens that group.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from didi_cli.errors import DataError, first_line

FloatArray = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

CANONICAL_KEYS = ("observations", "actions", "rewards", "terminals", "timeouts")


@dataclass(frozen=True)
class Episodes:
    """Flat transitions.

    observations: (N, obs_dim) float32; actions: (N, act_dim) float32;
    rewards: (N,) float32 (NaN throughout, read-only and no memory, where the reader was
    told not to read them: ``read_episodes(..., rewards=False)``); terminals, timeouts:
    (N,) bool.
    """

    observations: FloatArray
    actions: FloatArray
    rewards: FloatArray
    terminals: BoolArray
    timeouts: BoolArray
    # (N, obs_dim + act_dim) where observations and actions are its column views (as
    # read_episodes makes them): segment rows without a second copy of the data
    rows: FloatArray | None = field(default=None, compare=False, repr=False)

    @property
    def num_transitions(self) -> int:
        return int(self.observations.shape[0])

    @property
    def obs_dim(self) -> int:
        return int(self.observations.shape[1])

    @property
    def act_dim(self) -> int:
        return int(self.actions.shape[1])

    @property
    def episode_ends(self) -> IntArray:
        """One-past-the-end index of each episode, (E,) int64."""
        return (np.flatnonzero(self.terminals | self.timeouts) + 1).astype(np.int64)

    @property
    def episode_starts(self) -> IntArray:
        ends = self.episode_ends
        return np.concatenate([[0], ends[:-1]]).astype(np.int64)

    @property
    def num_episodes(self) -> int:
        return int(self.episode_ends.shape[0])

    def episode_slices(self) -> list[slice]:
        return [
            slice(int(s), int(e))
            for s, e in zip(self.episode_starts, self.episode_ends, strict=True)
        ]


@dataclass(frozen=True)
class EvalLabels:
    """Labels that only evaluation may read. mode: (N,) int64, one per transition."""

    mode: IntArray
    names: tuple[str, ...] = field(default_factory=tuple)


def from_episode_list(
    observations: Sequence[npt.NDArray[Any]],
    actions: Sequence[npt.NDArray[Any]],
    rewards: Sequence[npt.NDArray[Any]] | None = None,
    terminated: Sequence[bool] | None = None,
    *,
    source: str,
) -> Episodes:
    """Builds flat Episodes from per-episode arrays (T_i rows each).

    The last row of episode i is marked terminal when terminated[i], else timeout.
    """
    if not observations:
        raise DataError(
            f"{source} holds no episodes", hint="check that the file is the dataset you meant"
        )
    lengths = [len(np.asarray(o)) for o in observations]
    for name, parts in (("observations", observations), ("actions", actions)):
        widths = {np.asarray(p).shape[1:] for p in parts}
        if len(widths) > 1:  # episodes of two datasets, or a damaged one
            raise DataError(
                f"{source}: episodes' {name} differ in shape ({', '.join(map(str, widths))})",
                hint="every episode of a dataset has the same observation and action size",
            )
    for i, (n, a) in enumerate(zip(lengths, actions, strict=True)):
        if n == 0:
            raise DataError(
                f"{source}: episode {i} is empty", hint="remove empty episodes from the source"
            )
        if len(np.asarray(a)) != n:
            raise DataError(
                f"{source}: episode {i} has {n} observations but {len(np.asarray(a))} actions",
                hint="every episode needs one action per observation",
            )
    ends = np.cumsum(lengths) - 1
    terminals = np.zeros(sum(lengths), dtype=bool)
    timeouts = np.zeros(sum(lengths), dtype=bool)
    for i, end in enumerate(ends):
        if terminated is not None and terminated[i]:
            terminals[end] = True
        else:
            timeouts[end] = True
    rew = (
        np.concatenate([np.asarray(r, dtype=np.float32).reshape(-1) for r in rewards])
        if rewards is not None
        else np.zeros(sum(lengths), dtype=np.float32)
    )
    episodes = Episodes(
        observations=_as_2d(
            np.concatenate([np.asarray(o, dtype=np.float32) for o in observations])
        ),
        actions=_as_2d(np.concatenate([np.asarray(a, dtype=np.float32) for a in actions])),
        rewards=rew,
        terminals=terminals,
        timeouts=timeouts,
    )
    validate(episodes, source=source)
    return episodes


def _as_2d(array: np.ndarray) -> FloatArray:
    return array.reshape(array.shape[0], -1).astype(np.float32, copy=False)


def validate(episodes: Episodes, *, source: str, rewards: bool = True) -> None:
    """Raises DataError naming the first problem: shapes, lengths, NaN/inf, empty data
    (rewards=False: the rewards were not read, their values are not checked)."""
    n = episodes.observations.shape[0]
    if n == 0:
        raise DataError(
            f"{source} holds no transitions", hint="check that the file is the dataset you meant"
        )
    if episodes.observations.ndim != 2 or episodes.actions.ndim != 2:
        raise DataError(
            f"{source}: observations and actions must be 2-D (N, dim), got "
            f"{episodes.observations.shape} and {episodes.actions.shape}",
            hint="flatten per-step arrays to one row per transition",
        )
    for key in CANONICAL_KEYS[1:]:
        length = getattr(episodes, key).shape[0]
        if length != n:
            raise DataError(
                f"{source}: '{key}' has {length} rows but 'observations' has {n}",
                hint="every array needs one row per transition",
            )
    for key in ("observations", "actions", "rewards")[: 3 if rewards else 2]:
        values = getattr(episodes, key)
        for start in range(0, n, BLOCK):  # blockwise: a mask of the whole is a copy's worth
            bad = ~np.isfinite(values[start : start + BLOCK])
            if bad.any():
                row = start + int(np.argwhere(bad)[0][0])
                count = sum(
                    int((~np.isfinite(values[i : i + BLOCK])).sum()) for i in range(0, n, BLOCK)
                )
                raise DataError(
                    f"{source}: '{key}' holds {count} NaN or inf values (first at row {row})",
                    hint="clean or drop those transitions before importing",
                )
    if not (episodes.terminals[-1] or episodes.timeouts[-1]):
        raise DataError(
            f"{source}: the last transition ends no episode",
            hint="mark it in 'timeouts' (or 'terminals') so every episode is closed",
        )


@contextmanager
def h5_writer(path: Path) -> Iterator[Any]:
    """An HDF5 file open for writing through a Python file object. A failed write (a full
    disk) then raises in Python; HDF5 writing on its own descriptor crashes the process."""
    import h5py

    with path.open("wb") as raw, h5py.File(raw, "w") as f:
        yield f


def write_episodes(
    path: Path, episodes: Episodes, labels: EvalLabels | None = None, **attrs: str
) -> None:
    """Writes the canonical HDF5 layout; labels go to the separate 'infos/' group."""
    with h5_writer(path) as f:
        for key in CANONICAL_KEYS:
            f.create_dataset(key, data=getattr(episodes, key))
        if labels is not None:
            info = f.create_group("infos")
            info.create_dataset("mode", data=labels.mode)
            info.attrs["mode_names"] = list(labels.names)
        for key, value in attrs.items():
            f.attrs[key] = value


def open_h5(path: Path):  # type: ignore[no-untyped-def]
    import h5py

    if not path.exists():
        raise DataError(
            f"file not found: {path}", hint="check the path, or fetch the dataset again"
        )
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise DataError(
            f"{path} is not a readable HDF5 file ({first_line(exc)})",
            hint="the file is truncated or corrupt: download or export it again",
        ) from None


def available_memory() -> int:
    """Bytes of memory available to a new allocation (MemAvailable), or a large number
    where the platform does not say."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (OSError, ValueError, AttributeError):
        return 1 << 62


def check_array(
    shape: tuple[int, ...], dtype: np.dtype[Any], *, name: str, source: str, memory: int
) -> None:
    """Refuses an array that is not numeric, has no rows, or would not fit in ``memory``
    bytes once read (as float32 beside its stored form)."""
    check_kind(shape, dtype, name=name, source=source)
    check_fits(shape, dtype, name=name, source=source, memory=memory)


def check_kind(shape: tuple[int, ...], dtype: np.dtype[Any], *, name: str, source: str) -> None:
    if len(shape) == 0:
        raise DataError(
            f"{source}: '{name}' is a scalar, not an array of one row per transition",
            hint="store one row per transition",
        )
    if dtype.kind == "c":
        raise DataError(
            f"{source}: '{name}' holds complex numbers; didi would lose their imaginary part",
            hint="store real values (for example the real and imaginary parts as columns)",
        )
    if dtype.kind not in "biuf":
        raise DataError(
            f"{source}: '{name}' holds {dtype} values, not numbers",
            hint="store numeric arrays (float, int or bool)",
        )


def check_fits(
    shape: tuple[int, ...], dtype: np.dtype[Any], *, name: str, source: str, memory: int
) -> None:
    count = math.prod(shape)
    needed = count * dtype.itemsize + count * 4
    if needed > memory:
        raise DataError(
            f"{source}: '{name}' declares shape {shape} ({needed / 1e9:.1f} GB to read), more "
            f"than the {memory / 1e9:.1f} GB of memory available",
            hint="check the file (a damaged header can declare any size) or use a bigger machine",
        )


def read_h5_array(group: Any, name: str, *, source: str, memory: int | None = None) -> np.ndarray:
    """``group[name]`` read whole, after checking that it is a numeric dataset whose data
    the file actually holds (a chunk never written reads as zeros) and that fits in memory."""
    item = checked_dataset(group, name, source=source, memory=memory)
    try:
        return np.asarray(item[()])
    except (OSError, ValueError, TypeError) as exc:
        raise _unreadable(source, name, exc) from None


def _unreadable(source: str, name: str, exc: BaseException) -> DataError:
    return DataError(
        f"{source}: '{name}' could not be read ({first_line(exc)})",
        hint="the file is truncated or corrupt: download or export it again",
    )


# rows read (and checked) at a time: the only temporary of a whole read. Small, so the
# temporaries are reused rather than left behind in the heap (1 << 20 left 30 MB there
# at 10M transitions: results/scale.md)
BLOCK = 1 << 16


def _read_rows(f: Any, source: str) -> tuple[FloatArray, int]:
    """(rows, obs_dim): observations and actions read into one (N, obs_dim + act_dim)
    float32 buffer, block by block, so that training's segment rows are the data itself
    and not a second copy of it."""
    obs, act = (checked_dataset(f, key, source=source) for key in ("observations", "actions"))
    n = int(obs.shape[0]) if obs.ndim else 0
    if act.ndim == 0 or act.shape[0] != n:
        raise DataError(
            f"{source}: 'actions' has {act.shape[0] if act.ndim else 0} rows but "
            f"'observations' has {n}",
            hint="every array needs one row per transition",
        )
    do, da = (math.prod(item.shape[1:]) for item in (obs, act))
    rows = np.empty((n, do + da), dtype=np.float32)
    for name, item, cols in (
        ("observations", obs, slice(0, do)),
        ("actions", act, slice(do, None)),
    ):
        try:
            for a in range(0, n, BLOCK):
                b = min(n, a + BLOCK)
                rows[a:b, cols] = np.asarray(item[a:b], dtype=np.float32).reshape(b - a, -1)
        except (OSError, ValueError, TypeError) as exc:
            raise _unreadable(source, name, exc) from None
    return rows, do


def checked_dataset(group: Any, name: str, *, source: str, memory: int | None = None) -> Any:
    """``group[name]`` once it is known to be a numeric dataset the file holds the data of
    and that fits in memory (not read yet)."""
    import h5py

    if name not in group:
        raise DataError(f"{source} lacks '{name}'", hint="the file is incomplete")
    item = group[name]
    if not isinstance(item, h5py.Dataset):
        kind = "a group" if isinstance(item, h5py.Group) else "not a dataset"
        raise DataError(
            f"{source}: '{name}' is {kind}, not an array", hint="store it as an HDF5 dataset"
        )
    shape = tuple(item.shape)
    check_kind(shape, item.dtype, name=name, source=source)
    _check_allocated(item, name=name, source=source)  # what the file holds, before its size
    available = available_memory() if memory is None else memory
    check_fits(shape, item.dtype, name=name, source=source, memory=available)
    return item


def _check_allocated(item: Any, *, name: str, source: str) -> None:
    if item.size == 0:
        return
    if item.chunks is not None:
        expected = math.prod(-(-n // c) for n, c in zip(item.shape, item.chunks, strict=True))
        stored = item.id.get_num_chunks()
        if stored < expected:
            raise DataError(
                f"{source}: '{name}' is missing {expected - stored} of its {expected} chunks",
                hint="the file is truncated or damaged: download or export it again",
            )
    elif item.compression is None and item.id.get_storage_size() < item.nbytes:
        raise DataError(
            f"{source}: '{name}' declares {item.nbytes} bytes but the file holds "
            f"{item.id.get_storage_size()}",
            hint="the file is truncated or damaged: download or export it again",
        )


def read_episodes(path: Path, *, rewards: bool = True) -> Episodes:
    """Reads and validates the canonical arrays. Never reads 'infos/'. rewards=False leaves
    the rewards unread (NaN, no memory: what trains a prior never reads them)."""
    with open_h5(path) as f:
        missing = [k for k in CANONICAL_KEYS if k not in f]
        if missing:
            raise DataError(
                f"{path} lacks the key(s) {', '.join(missing)}",
                hint=f"a didi dataset file holds {', '.join(CANONICAL_KEYS)}",
            )
        rows, d = _read_rows(f, str(path))
        keys = [k for k in CANONICAL_KEYS[2:] if rewards or k != "rewards"]
        arrays = {k: read_h5_array(f, k, source=str(path)) for k in keys}
    reward = (
        np.asarray(arrays["rewards"], dtype=np.float32).reshape(-1)
        if rewards
        else np.broadcast_to(np.float32(np.nan), (rows.shape[0],))
    )
    episodes = Episodes(
        observations=rows[:, :d],
        actions=rows[:, d:],
        rows=rows,
        rewards=reward,
        terminals=np.asarray(arrays["terminals"], dtype=bool).reshape(-1),
        timeouts=np.asarray(arrays["timeouts"], dtype=bool).reshape(-1),
    )
    validate(episodes, source=str(path), rewards=rewards)
    return episodes


def read_eval_labels(path: Path) -> EvalLabels | None:
    """Evaluation only: the per-transition strategy labels, or None when absent."""
    with open_h5(path) as f:
        if "infos/mode" not in f:
            return None
        names = tuple(str(n) for n in f["infos"].attrs.get("mode_names", ()))
        return EvalLabels(mode=np.asarray(f["infos/mode"][()], dtype=np.int64), names=names)
