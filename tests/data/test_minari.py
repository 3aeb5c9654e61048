"""Minari datasets: the Arrow (and Parquet) backend and metadata.json."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from data.formats import write_minari_arrow
from didi_cli.data.importers import detect_format, import_path
from didi_cli.data.minari import import_minari
from didi_cli.errors import DataError
from helpers import episode_arrays, write_minari

pytest.importorskip("pyarrow")
WRITE = {
    "format": "arrow",
    "partitioning": ["episode_id"],
    "existing_data_behavior": "overwrite_or_ignore",
}


@pytest.mark.parametrize("backend", ["arrow", "parquet"])
def test_arrow_backend_imports_exactly(tmp_path: Path, backend: str) -> None:
    arrays = episode_arrays([5, 7, 4] + [2] * 9)  # ids 10 and 11 sort after 9, not after 1
    root = write_minari_arrow(tmp_path / "test" / "toy" / "arrow-v0", arrays, backend=backend)
    assert sorted(p.name for p in (root / "data").iterdir())[:3] == ["0", "1", "10"]
    assert detect_format(root) == "minari"
    imported = import_path(root)
    for key, value in arrays.items():
        np.testing.assert_array_equal(getattr(imported.episodes, key), value, err_msg=key)
    assert imported.episodes.episode_ends.tolist()[:3] == [5, 12, 16]
    assert imported.env == "didi/PushT-v0"
    assert (imported.notes["ref_min_score"], imported.notes["ref_max_score"]) == (-1.0, 3.0)
    assert imported.notes["minari_backend"] == backend


def test_hive_named_episode_directories(tmp_path: Path) -> None:
    arrays = episode_arrays([3, 4])
    root = write_minari_arrow(tmp_path / "m", arrays, env_id=None, refs=None)
    for i in (0, 1):
        (root / "data" / str(i)).rename(root / "data" / f"episode_id={i}")
    imported = import_minari(root)
    np.testing.assert_array_equal(imported.episodes.observations, arrays["observations"])
    assert imported.env is None and "ref_min_score" not in imported.notes


def test_hdf5_backend_reads_metadata_too(tmp_path: Path) -> None:
    root = write_minari(tmp_path / "h", episode_arrays([3, 3]))
    meta = {"dataset_id": "x/y-v0", "data_format": "hdf5", "ref_max_score": 10}
    meta["env_spec"] = json.dumps({"id": "Hopper-v5", "entry_point": "x:Y"})
    (root / "data" / "metadata.json").write_text(json.dumps(meta))
    imported = import_minari(root)
    assert imported.env == "Hopper-v5" and imported.notes["ref_max_score"] == 10.0
    assert imported.episodes.episode_ends.tolist() == [3, 6]


def test_empty_and_dictionary_episodes_are_refused(tmp_path: Path) -> None:
    import pyarrow as pa
    import pyarrow.dataset as ds

    root = write_minari_arrow(tmp_path / "m", episode_arrays([3, 4]))
    shutil.rmtree(root / "data" / "1")
    one = {
        "episode_id": [1],
        "observations": pa.array([[0.0, 0.0, 0.0]], pa.list_(pa.float32(), 3)),
    }
    for key in ("actions", "rewards", "terminations", "truncations"):
        one[key] = pa.array([0.0])
    ds.write_dataset(pa.table(one), root / "data", **WRITE)
    with pytest.raises(DataError, match="episode 1 is empty"):
        import_minari(root)
    shutil.rmtree(root / "data" / "1")
    nested = dict(one, episode_id=[1, 1])
    nested["observations"] = pa.array([{"a": 1.0}, {"a": 2.0}])
    for key in ("actions", "rewards", "terminations", "truncations"):
        nested[key] = pa.array([0.0, 0.0])
    ds.write_dataset(pa.table(nested), root / "data", **WRITE)
    with pytest.raises(DataError, match="dictionary observations"):
        import_minari(root)
