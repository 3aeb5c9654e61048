from __future__ import annotations

import zipfile
from pathlib import Path

import h5py
import numpy as np
import pytest

from didi_cli.data.episodes import read_episodes, write_episodes
from didi_cli.data.importers import detect_format, import_d4rl, import_minari, import_zarr
from didi_cli.errors import DataError
from helpers import SHARED_PUSHT, episode_arrays, write_d4rl, write_minari, write_zarr


def test_d4rl_imports_exactly(d4rl_file: tuple[Path, dict[str, np.ndarray]]) -> None:
    path, arrays = d4rl_file
    assert detect_format(path) == "d4rl"
    got = import_d4rl(path).episodes
    for key, value in arrays.items():
        np.testing.assert_array_equal(getattr(got, key), value)
    assert got.episode_ends.tolist() == [5, 12, 16]


def test_d4rl_trailing_episode_is_closed(tmp_path: Path) -> None:
    arrays = episode_arrays([4, 6])
    arrays["timeouts"][-1] = False
    imported = import_d4rl(write_d4rl(tmp_path / "x.hdf5", arrays))
    assert imported.episodes.episode_ends.tolist() == [4, 10]
    assert "trailing_episode" in imported.notes


def test_minari_imports_exactly(tmp_path: Path) -> None:
    arrays = episode_arrays([5, 7, 4])
    root = write_minari(tmp_path / "mujoco" / "toy" / "expert-v0", arrays)
    assert detect_format(root) == "minari"
    got = import_minari(root).episodes
    for key, value in arrays.items():
        np.testing.assert_array_equal(getattr(got, key), value)


def test_zarr_directory_and_zip(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    state = rng.uniform(0, 512, (10, 5)).astype(np.float32)
    action = rng.uniform(0, 512, (10, 2)).astype(np.float32)
    store = write_zarr(tmp_path / "demo.zarr", state, action, np.array([3, 10]))
    got = import_zarr(store)
    assert not got.has_rewards
    np.testing.assert_array_equal(got.episodes.observations, state)
    np.testing.assert_array_equal(got.episodes.actions, action)
    assert got.episodes.episode_ends.tolist() == [3, 10]
    archive = tmp_path / "demo.zip"
    with zipfile.ZipFile(archive, "w") as z:
        for file in store.rglob("*"):
            z.write(file, Path("inner") / file.relative_to(tmp_path))
    assert detect_format(archive) == "zarr"
    from_zip = import_zarr(archive, member="inner/demo.zarr")
    np.testing.assert_array_equal(from_zip.episodes.observations, state)


@pytest.mark.skipif(not SHARED_PUSHT.exists(), reason="shared Push-T data not present")
def test_shared_pusht_counts() -> None:
    got = import_zarr(SHARED_PUSHT).episodes
    assert (got.num_episodes, got.num_transitions, got.obs_dim, got.act_dim) == (206, 25650, 5, 2)


def test_zarr_empty_episode_refused(tmp_path: Path) -> None:
    store = write_zarr(
        tmp_path / "bad.zarr",
        np.zeros((6, 5), np.float32),
        np.zeros((6, 2), np.float32),
        np.array([3, 3, 6]),
    )
    with pytest.raises(DataError, match="empty or overlapping"):
        import_zarr(store)


def test_canonical_roundtrip_and_validation(
    tmp_path: Path, d4rl_file: tuple[Path, dict[str, np.ndarray]]
) -> None:
    episodes = import_d4rl(d4rl_file[0]).episodes
    write_episodes(tmp_path / "data.h5", episodes)
    again = read_episodes(tmp_path / "data.h5")
    np.testing.assert_array_equal(again.observations, episodes.observations)
    with h5py.File(tmp_path / "data.h5", "a") as f:
        del f["rewards"]
    with pytest.raises(DataError, match="lacks the key"):
        read_episodes(tmp_path / "data.h5")
