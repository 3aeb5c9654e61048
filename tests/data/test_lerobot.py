"""LeRobot datasets, format v2.1 and v3.0, built with pyarrow in the test."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from data.formats import write_lerobot
from didi_cli.data.importers import detect_format, import_path
from didi_cli.data.lerobot import import_lerobot
from didi_cli.errors import DataError
from helpers import episode_arrays

pytest.importorskip("pyarrow")

LENGTHS = [5, 7, 4, 6, 3]


@pytest.mark.parametrize("version", ["v2.1", "v3.0"])
def test_both_versions_import_exactly(tmp_path: Path, version: str) -> None:
    arrays = episode_arrays(LENGTHS, obs_dim=2, act_dim=2)
    root = write_lerobot(tmp_path / "pusht", arrays, version)
    assert detect_format(root) == "lerobot"
    imported = import_path(root)
    got = imported.episodes
    # v3.0's files hold the episodes in reverse order with shuffled rows: sorted back
    for key, value in arrays.items():
        np.testing.assert_array_equal(getattr(got, key), value, err_msg=key)
    assert got.episode_ends.tolist() == [5, 12, 16, 22, 25]
    assert got.terminals.nonzero()[0].tolist() == [4]  # next.success on the last frame
    assert imported.has_rewards and imported.format == "lerobot"
    assert imported.notes["lerobot_version"] == version
    assert "observation.image (video)" in imported.notes["features_left_out"]


def test_without_next_reward_is_reward_less(tmp_path: Path) -> None:
    arrays = episode_arrays([4, 4])
    imported = import_lerobot(write_lerobot(tmp_path / "d", arrays, "v3.0", rewards=False))
    assert not imported.has_rewards
    assert not imported.episodes.rewards.any()
    np.testing.assert_array_equal(imported.episodes.actions, arrays["actions"])


def test_a_missing_data_file_is_refused(tmp_path: Path) -> None:
    root = write_lerobot(tmp_path / "d", episode_arrays(LENGTHS), "v2.1")
    (root / "data" / "chunk-000" / "episode_000003.parquet").unlink()
    with pytest.raises(DataError, match="1 of 5 listed episodes have no frames"):
        import_lerobot(root)


def test_v3_episode_list_checks_lengths(tmp_path: Path) -> None:
    import pyarrow.parquet as pq

    root = write_lerobot(tmp_path / "d", episode_arrays(LENGTHS), "v3.0")
    listing = root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    table = pq.read_table(listing)
    lengths = table.column("length").to_pylist()
    lengths[1] += 1
    pq.write_table(table.set_column(2, "length", [lengths]), listing)
    with pytest.raises(DataError, match="episode 1 has 7 frames; the episode list says 8"):
        import_lerobot(root)


def test_total_frames_checked_without_an_episode_list(tmp_path: Path) -> None:
    root = write_lerobot(tmp_path / "d", episode_arrays(LENGTHS), "v2.1")
    (root / "meta" / "episodes.jsonl").unlink()
    info = json.loads((root / "meta" / "info.json").read_text())
    info["total_frames"] = 99
    (root / "meta" / "info.json").write_text(json.dumps(info))
    with pytest.raises(DataError, match=re.escape("holds 25 frames; meta/info.json declares 99")):
        import_lerobot(root)


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        ({"codebase_version": "v1.6"}, "codebase_version 'v1.6' is not supported"),
        ({"data_path": "../../{x}.parquet"}, "points outside the dataset"),
    ],
)
def test_bad_info_is_refused(tmp_path: Path, change: dict[str, str], needle: str) -> None:
    root = write_lerobot(tmp_path / "d", episode_arrays([3, 3]), "v3.0")
    info = json.loads((root / "meta" / "info.json").read_text())
    (root / "meta" / "info.json").write_text(json.dumps({**info, **change}))
    with pytest.raises(DataError, match=re.escape(needle)):
        import_lerobot(root)


def test_no_state_feature_names_what_there_is(tmp_path: Path) -> None:
    root = write_lerobot(tmp_path / "d", episode_arrays([3, 3]), "v3.0")
    info = json.loads((root / "meta" / "info.json").read_text())
    info["features"]["observation.environment_state"] = info["features"].pop("observation.state")
    (root / "meta" / "info.json").write_text(json.dumps(info))
    with pytest.raises(
        DataError, match=re.escape("other numeric features are: observation.environment_state")
    ):
        import_lerobot(root)


def test_a_damaged_parquet_file(tmp_path: Path) -> None:
    root = write_lerobot(tmp_path / "d", episode_arrays([3, 3]), "v2.1")
    file = root / "data" / "chunk-000" / "episode_000001.parquet"
    file.write_bytes(file.read_bytes()[:40])
    with pytest.raises(
        DataError, match=re.escape("episode_000001.parquet is not a readable Parquet")
    ):
        import_lerobot(root)


def test_a_file_of_another_width_is_refused(tmp_path: Path) -> None:
    """An episode file from another dataset (3-d states among 2-d ones) is one DataError."""
    root = write_lerobot(tmp_path / "d", episode_arrays([3, 3], obs_dim=2), "v2.1")
    other = write_lerobot(tmp_path / "other", episode_arrays([3, 3], obs_dim=3), "v2.1")
    name = Path("data") / "chunk-000" / "episode_000001.parquet"
    (root / name).write_bytes((other / name).read_bytes())
    with pytest.raises(DataError, match=r"'observation.state' has \(3,\) values per frame"):
        import_lerobot(root)
