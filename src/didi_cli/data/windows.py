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
    """Start indices of every full window of ``horizon`` rows inside an episode."""

    episodes: Episodes
    horizon: int
    starts: IntArray  # (S,) row index of each segment's first step
    episode_of: IntArray  # (S,) which episode each segment belongs to

    @cached_property
    def ends(self) -> IntArray:
        """(S,) the row after the last of each segment's episode."""
        return self.episodes.episode_ends[self.episode_of].astype(np.int64)

    @cached_property
    def firsts(self) -> IntArray:
        """(S,) the first row of each segment's episode."""
        return self.episodes.episode_starts[self.episode_of].astype(np.int64)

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
        rows = self.rows
        offsets = self.starts[index][:, None] + np.arange(self.horizon)[None, :]
        return rows[np.minimum(offsets, self.ends[index][:, None] - 1)]

    def subset(self, episode_ids: IntArray) -> Segments:
        keep = np.isin(self.episode_of, episode_ids)
        subset = Segments(self.episodes, self.horizon, self.starts[keep], self.episode_of[keep])
        if "rows" in self.__dict__:  # share the concatenated rows instead of rebuilding them
            subset.__dict__["rows"] = self.rows
        return subset


def make_segments(episodes: Episodes, horizon: int, *, pad_end: bool = False) -> Segments:
    starts, owners = [], []
    for i, (s, e) in enumerate(zip(episodes.episode_starts, episodes.episode_ends, strict=True)):
        count = int(e - s) if pad_end else int(e - s) - horizon + 1
        if count > 0:
            starts.append(np.arange(s, s + count))
            owners.append(np.full(count, i))
    if not starts:
        longest = int(np.max(episodes.episode_ends - episodes.episode_starts))
        raise DataError(
            f"no episode is as long as the horizon {horizon} (the longest has {longest} steps)",
            hint=f"choose --set horizon=N with N <= {longest}",
        )
    return Segments(
        episodes,
        horizon,
        np.concatenate(starts).astype(np.int64),
        np.concatenate(owners).astype(np.int64),
    )


def split_episodes(num_episodes: int, val_fraction: float, seed: int) -> tuple[IntArray, IntArray]:
    """(train episode ids, validation episode ids); validation gets at least one episode."""
    order = np.random.default_rng(seed).permutation(num_episodes)
    n_val = (
        min(max(1, round(num_episodes * val_fraction)), num_episodes - 1) if num_episodes > 1 else 0
    )
    return np.sort(order[n_val:]).astype(np.int64), np.sort(order[:n_val]).astype(np.int64)
