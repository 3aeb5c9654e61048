"""Trajectory segments of horizon H cut from episodes, and a split by whole episodes.

A segment row is [observation, action] (obs_dim + act_dim features); a segment never
crosses an episode boundary. With ``pad_end`` a segment starts at every step and the rows
past its episode's end repeat the episode's last row (what a policy that must act up to
the last state imitates there: staying put).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

from didi_cli.data.episodes import Episodes
from didi_cli.errors import DataError

IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class Segments:
    """Every window of ``horizon`` rows inside the episodes, numbered episode by episode.

    Held as one (episode, count) pair per episode, never as an index of every window:
    window i lies in the episode whose running count passes i (``locate``), so the index
    grows with the episodes, not the transitions (results/scale.md).
    """

    episodes: Episodes
    horizon: int
    ids: IntArray  # (E,) the episodes that hold windows, ascending
    counts: IntArray  # (E,) how many windows each holds

    @cached_property
    def before(self) -> IntArray:
        """(E + 1,) the windows before each episode's first; the last entry counts all."""
        return np.concatenate([[0], np.cumsum(self.counts)]).astype(np.int64)

    def __len__(self) -> int:
        return int(self.before[-1])

    @cached_property
    def firsts(self) -> IntArray:
        """(E,) each episode's first row."""
        return self.episodes.episode_starts[self.ids].astype(np.int64)

    @cached_property
    def ends(self) -> IntArray:
        """(E,) the row after each episode's last: padded windows stop there."""
        return self.episodes.episode_ends[self.ids].astype(np.int64)

    def locate(self, index: IntArray) -> tuple[IntArray, IntArray]:
        """(first row of each window, the position of its episode in ``ids``)."""
        owner = np.searchsorted(self.before[1:], index, side="right")
        return self.firsts[owner] + index - self.before[owner], owner

    @cached_property
    def starts(self) -> IntArray:
        """(S,) every window's first row: a copy per window, where every window is wanted."""
        return self.locate(np.arange(len(self), dtype=np.int64))[0]

    @cached_property
    def rows(self) -> npt.NDArray[np.float32]:
        """(N, obs_dim + act_dim): every transition as a segment row (the episodes' own
        buffer where they were read into one)."""
        if self.episodes.rows is not None:
            return self.episodes.rows
        return np.concatenate([self.episodes.observations, self.episodes.actions], axis=1)

    def spans(self, episode_ids: IntArray) -> list[tuple[int, int]]:
        """The row ranges of those episodes, neighbours merged."""
        merged: list[tuple[int, int]] = []
        starts, ends = self.episodes.episode_starts, self.episodes.episode_ends
        for a, b in zip(starts[episode_ids].tolist(), ends[episode_ids].tolist(), strict=True):
            if merged and merged[-1][1] == a:
                merged[-1] = (merged[-1][0], b)
            else:
                merged.append((a, b))
        return merged

    def gather(self, index: IntArray) -> npt.NDArray[np.float32]:
        """(len(index), H, obs_dim + act_dim) segments."""
        first, owner = self.locate(np.asarray(index, dtype=np.int64))
        offsets = first[:, None] + np.arange(self.horizon)[None, :]
        return self.rows[np.minimum(offsets, self.ends[owner][:, None] - 1)]

    def subset(self, episode_ids: IntArray) -> Segments:
        keep = np.isin(self.ids, episode_ids)
        subset = Segments(self.episodes, self.horizon, self.ids[keep], self.counts[keep])
        if "rows" in self.__dict__:  # share the concatenated rows instead of rebuilding them
            subset.__dict__["rows"] = self.rows
        return subset


def make_segments(episodes: Episodes, horizon: int, *, pad_end: bool = False) -> Segments:
    """With ``pad_end`` a window starts at every step; else only where ``horizon`` rows fit."""
    lengths = (episodes.episode_ends - episodes.episode_starts).astype(np.int64)
    counts = lengths if pad_end else lengths - horizon + 1
    ids = np.flatnonzero(counts > 0).astype(np.int64)
    if not len(ids):
        raise DataError(
            f"no episode is as long as the horizon {horizon} (the longest has "
            f"{int(lengths.max())} steps)",
            hint=f"choose --set horizon=N with N <= {int(lengths.max())}",
        )
    return Segments(episodes, horizon, ids, counts[ids])


def split_episodes(num_episodes: int, val_fraction: float, seed: int) -> tuple[IntArray, IntArray]:
    """(train episode ids, validation episode ids); validation gets at least one episode."""
    order = np.random.default_rng(seed).permutation(num_episodes)
    n_val = (
        min(max(1, round(num_episodes * val_fraction)), num_episodes - 1) if num_episodes > 1 else 0
    )
    return np.sort(order[n_val:]).astype(np.int64), np.sort(order[:n_val]).astype(np.int64)
