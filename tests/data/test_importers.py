from __future__ import annotations

import json
import pickle
import re
import struct
import zipfile
from pathlib import Path

import h5py
import numpy as np
import pytest

from didi_cli.data.episodes import read_episodes, write_episodes
from didi_cli.data.importers import (
    FORMATS,
    detect_format,
    import_d4rl,
    import_minari,
    import_path,
    import_zarr,
)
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


def test_d4rl_without_rewards_is_reward_less(tmp_path: Path) -> None:
    arrays = episode_arrays([4, 6])
    del arrays["rewards"]
    imported = import_d4rl(write_d4rl(tmp_path / "norew.hdf5", arrays))
    assert not imported.has_rewards
    assert not imported.episodes.rewards.any()
    np.testing.assert_array_equal(imported.episodes.observations, arrays["observations"])
    assert imported.episodes.episode_ends.tolist() == [4, 10]


def _tfrecord(payload: bytes) -> bytes:
    """One TFRecord record; its CRC-32C computed bit by bit (didi's reader uses a table)."""

    def masked(data: bytes) -> int:
        crc = 0xFFFFFFFF
        for byte in data:
            crc ^= byte
            for _ in range(8):
                crc = (crc >> 1) ^ (0x82F63B78 & -(crc & 1))
        crc ^= 0xFFFFFFFF
        return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF

    length = struct.pack("<Q", len(payload))
    return length + struct.pack("<I", masked(length)) + payload + struct.pack("<I", masked(payload))


def _not_hdf5_files(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    """name -> (a file of that kind, the words the error must use for it)."""
    files: dict[str, tuple[Path, str]] = {}
    npz = tmp_path / "data.npz"
    np.savez(npz, observations=np.zeros((3, 2)), actions=np.zeros((3, 1)))
    files["npz"] = (npz, "(it is a NumPy .npz archive")
    pickled = tmp_path / "data.pkl"
    pickled.write_bytes(pickle.dumps({"observations": [1, 2, 3]}))
    files["pickle"] = (pickled, "(it is a Python pickle")
    record = tmp_path / "data.tfrecord"
    record.write_bytes(_tfrecord(b"\x0a\x05hello" * 3) + _tfrecord(b"more"))
    files["tfrecord"] = (record, "(it is a TFRecord file")
    as_json = tmp_path / "data.hdf5"  # the name says HDF5; the bytes decide
    as_json.write_text(json.dumps({"observations": [[0.0, 1.0]]}))
    files["json"] = (as_json, "(it is JSON text")
    csv = tmp_path / "data.csv"
    csv.write_text("obs_0,obs_1,action\n0.1,0.2,0.3\n")
    files["csv"] = (csv, "(it is CSV text")
    pa = pytest.importorskip("pyarrow")
    import pyarrow.feather as feather
    import pyarrow.parquet as pq

    table = pa.table({"observations": [1.0, 2.0]})
    pq.write_table(table, tmp_path / "data.parquet")
    files["parquet"] = (tmp_path / "data.parquet", "(it is a Parquet file")
    feather.write_feather(table, tmp_path / "data.arrow")
    files["arrow"] = (tmp_path / "data.arrow", "(it is an Arrow IPC file")
    return files


@pytest.mark.parametrize("kind", ["npz", "pickle", "tfrecord", "json", "csv", "parquet", "arrow"])
@pytest.mark.parametrize("fmt", [None, "d4rl", "minari"])
def test_files_that_are_not_hdf5_are_named(tmp_path: Path, kind: str, fmt: str | None) -> None:
    path, words = _not_hdf5_files(tmp_path)[kind]
    with pytest.raises(DataError, match=re.escape(words)) as caught:
        import_path(path, fmt)
    assert "truncated or corrupt" not in str(caught.value)
    assert caught.value.hint  # each names the fix


def test_random_bytes_are_still_truncated_or_corrupt(tmp_path: Path) -> None:
    path = tmp_path / "junk.hdf5"
    path.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(DataError, match="truncated or corrupt"):
        import_path(path)


@pytest.mark.parametrize("fmt", [None, *FORMATS])
def test_a_missing_path_is_not_found_in_every_format(tmp_path: Path, fmt: str | None) -> None:
    with pytest.raises(DataError, match="not found"):
        import_path(tmp_path / "nothing-here", fmt)


def test_episodes_of_two_sizes_are_one_data_error() -> None:
    """Minari and the zarr import build from episode lists: a mixed list is refused."""
    from didi_cli.data.episodes import from_episode_list

    obs = [np.zeros((3, 2), np.float32), np.zeros((3, 3), np.float32)]
    acts = [np.zeros((3, 2), np.float32)] * 2
    with pytest.raises(DataError, match="observations differ in shape"):
        from_episode_list(obs, acts, None, None, source="mixed")
