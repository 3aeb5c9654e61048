"""Reading a dataset file: block by block, and without the rewards where none are read."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from didi_cli.data import episodes as ep
from didi_cli.errors import DataError
from helpers import episode_arrays, write_d4rl


def test_rows_read_in_blocks_equal_the_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    arrays = episode_arrays([5, 7, 4])
    path = write_d4rl(tmp_path / "toy.hdf5", arrays)
    monkeypatch.setattr(ep, "BLOCK", 3)  # blocks that end inside episodes, and a short last one
    got = ep.read_episodes(path)
    np.testing.assert_array_equal(got.observations, arrays["observations"])
    np.testing.assert_array_equal(got.actions, arrays["actions"])
    np.testing.assert_array_equal(got.rewards, arrays["rewards"])
    assert got.rows is not None and np.shares_memory(got.rows, got.observations)


def test_rewards_left_unread_take_no_memory_and_cannot_pass_for_values(tmp_path: Path) -> None:
    arrays = episode_arrays([5, 7, 4])
    arrays["rewards"][3] = np.nan  # not read, so not refused
    path = write_d4rl(tmp_path / "toy.hdf5", arrays)
    got = ep.read_episodes(path, rewards=False)
    assert got.rewards.shape == (16,) and got.rewards.strides == (0,)
    assert np.isnan(got.rewards).all()  # any use of them shows, no silent zeros
    with pytest.raises(ValueError):
        got.rewards[0] = 1.0  # read-only
    np.testing.assert_array_equal(got.observations, arrays["observations"])
    assert got.episode_ends.tolist() == [5, 12, 16]
    with pytest.raises(DataError, match="'rewards' holds 1 NaN"):
        ep.read_episodes(path)  # read, they are checked
