"""Failures that need a real process or a whole run: a full disk, a kill at the worst
moment, a diverging run, a dataset too small for a metric, an import that changes shape."""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import zipfile
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest

from conftest import Result, copy_trained
from didi_cli.store import Store
from helpers import TINY_PRIOR, TINY_SKILLS, episode_arrays, store_files, write_d4rl

Didi = Callable[..., Result]


def _didi_process(
    *args: str, store: Path, file_limit: int | None = None
) -> subprocess.CompletedProcess[str]:
    def limit() -> None:
        if file_limit is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (file_limit, file_limit))

    env = {**os.environ, "DIDI_STORE": str(store)}
    return subprocess.run(
        [sys.executable, "-m", "didi_cli", *args],
        capture_output=True, text=True, env=env, preexec_fn=limit, timeout=300,
    )  # fmt: skip


def _only_error(stderr: str, needle: str) -> None:
    """The error is the last line and the only one; before it at most the progress log."""
    lines = stderr.splitlines()
    assert lines and lines[-1].startswith("error: ") and needle in lines[-1], stderr
    assert sum(line.startswith("error") for line in lines) == 1 and len(lines) <= 2, stderr
    assert "Traceback" not in stderr and "HDF5" not in stderr


@pytest.mark.parametrize("limit", [8 * 1024, 24 * 1024])
def test_a_full_disk_is_one_line_and_leaves_the_store_as_it_was(
    tmp_path: Path, trained: Path, limit: int
) -> None:
    """A file size limit stands in for a full disk: the write fails as it would."""
    store = tmp_path / "store"
    copy_trained(trained, store, ("dataset",))
    before = store_files(store)
    fetched = _didi_process("fetch-data", "push-f-mix", "--set", "episodes=30", store=store,
                            file_limit=limit)  # fmt: skip
    assert fetched.returncode == 6, fetched.stderr  # HDF5 crashed the process (exit 139)
    _only_error(fetched.stderr, "size limit")
    trained_prior = _didi_process(
        "train-prior", "--dataset", "dataset/push-t-mix", "--steps", "10", *TINY_PRIOR,
        store=store, file_limit=limit,
    )  # fmt: skip
    assert trained_prior.returncode == 6, trained_prior.stderr
    _only_error(trained_prior.stderr, "size limit")
    after = {k: v for k, v in store_files(store).items() if not k.startswith(".runs/")}
    assert after == before  # no artifact, no draft: only the run's own directory, to resume


def test_a_damaged_zarr_archive_says_so_in_one_line(tmp_path: Path) -> None:
    """zarr reads chunks in asyncio tasks; the ones that failed after the first used to be
    logged at exit, hundreds of lines of tracebacks."""
    import zarr
    from numcodecs import Blosc

    rng = np.random.default_rng(0)
    group = zarr.open_group(str(tmp_path / "z"), mode="w", zarr_format=2)
    for key, dim in (("data/state", 5), ("data/action", 2)):
        group.create_array(key, data=rng.normal(size=(6000, dim)).astype(np.float32),
                           chunks=(50, dim), compressors=Blosc(cname="zstd"))  # fmt: skip
    group.create_array("meta/episode_ends", data=np.arange(100, 6001, 100))
    archive = tmp_path / "z.zip"
    with zipfile.ZipFile(archive, "w") as z:
        for file in sorted((tmp_path / "z").rglob("*")):
            data = file.read_bytes() if file.is_file() else None
            if data is None:
                continue
            name = file.relative_to(tmp_path / "z").as_posix()
            cut = "state/" in name and name.split("/")[-1][0].isdigit() and hash(name) % 3 == 0
            z.writestr(name, data[:20] if cut else data)
    done = _didi_process("fetch-data", "z", "--from", str(archive), store=tmp_path / "store")
    assert done.returncode == 3
    _only_error(done.stderr, "z.zip: 'data/state' rows")  # the archive, not a temporary dir


@pytest.mark.parametrize("moment", ["before the removal", "inside the removal"])
def test_a_kill_after_the_publish_does_not_publish_the_run_twice(
    didi: Didi, store: Path, prior: str, monkeypatch: pytest.MonkeyPatch, moment: str
) -> None:
    from didi_cli.train import loop

    real_rmtree, real_remove = loop.shutil.rmtree, loop.remove_run

    def cut_short(path: Path, *args: object, **kwargs: object) -> None:
        # a kill in the middle of deleting a run directory: its id went first
        if ".runs" in str(path) and (Path(path) / loop.RUN_FILE).exists():
            (Path(path) / loop.RUN_FILE).unlink()
            return
        real_rmtree(path, *args, **kwargs)  # type: ignore[arg-type]

    if moment == "before the removal":
        monkeypatch.setattr(loop, "remove_run", lambda directory: None)
    else:
        monkeypatch.setattr(loop.shutil, "rmtree", cut_short)
    args = ("train-prior", "--dataset", "dataset/push-t-mix", "--name", "once", "--steps", "10",
            "--json", *TINY_PRIOR)  # fmt: skip
    first = didi(*args)
    assert first.code == 0, first.stderr
    monkeypatch.setattr(loop, "remove_run", real_remove)
    monkeypatch.setattr(loop.shutil, "rmtree", real_rmtree)
    again = didi(*args, "--resume")
    assert again.code == 0, again.stderr
    assert again.json()["artifact"] == first.json()["artifact"] == "prior/once@v1"
    assert Store(store).versions("prior", "once") == [1]
    assert not (store / ".runs" / "prior-once").exists()
    assert not (store / ".runs" / ".prior-once.removing").exists()
    # and a new run of the same name trains and publishes v2, as asked
    assert didi(*args).json()["artifact"] == "prior/once@v2"


def test_a_diverging_run_publishes_nothing(didi: Didi, store: Path, prior: str) -> None:
    result = didi("train-prior", "--dataset", "dataset/push-t-mix", "--name", "boom", "--steps",
                  "20", "--set", "learning_rate=1e30", "--json", *TINY_PRIOR)  # fmt: skip
    assert result.code == 2
    assert "training diverged at step" in result.json()["error"]["message"]  # type: ignore[index]
    assert Store(store).versions("prior", "boom") == []


def test_evaluate_skips_what_a_small_dataset_cannot_support(
    didi: Didi, store: Path, tmp_path: Path
) -> None:
    """Three long episodes: every training episode holds an evaluated start state."""
    path = write_d4rl(tmp_path / "small.hdf5", episode_arrays([1000, 1000, 1000]))
    assert didi("fetch-data", "small", "--from", str(path)).code == 0
    assert didi("train-prior", "--dataset", "dataset/small", "--steps", "3", *TINY_PRIOR).code == 0
    trained = didi("train-skills", "--prior", "prior/small", "--steps", "3", *TINY_SKILLS,
                   "--set", "bank_states=32")  # fmt: skip
    assert trained.code == 0, trained.stderr
    result = didi("evaluate", "skills/small", "--json")
    assert result.code == 0, result.stderr
    report = result.json()
    metrics = report["metrics"]
    assert isinstance(metrics, dict) and "discriminability" in metrics and "diversity" in metrics
    assert "in_distribution_ratio" not in metrics
    notes = report["notes"]
    assert isinstance(notes, dict) and str(notes["in_distribution"]).startswith("skipped")


def test_an_import_that_flattens_says_so(didi: Didi, store: Path, tmp_path: Path) -> None:
    arrays = episode_arrays([4, 4])
    path = tmp_path / "cube.hdf5"
    with h5py.File(path, "w") as f:
        for key, value in arrays.items():
            f.create_dataset(key, data=value)
        del f["actions"]
        f.create_dataset("actions", data=np.ones((8, 2, 3), np.float32))
    result = didi("fetch-data", "cube", "--from", str(path))
    assert result.code == 0, result.stderr
    assert "flattened to 6 columns" in result.stderr
    notes = Store(store).resolve("dataset/cube").manifest.info["notes"]
    assert "flattened to 6 columns" in notes["actions_flattened"]


def test_list_names_a_damaged_manifest_and_lists_the_rest(
    didi: Didi, store: Path, prior: str
) -> None:
    (store / "prior" / "push-t-mix" / "v1" / "manifest.json").write_text("{cut")
    result = didi("list", "--json")
    assert result.code == 0
    listed = result.json()
    assert [a["ref"] for a in listed["artifacts"]] == ["dataset/push-t-mix@v1"]  # type: ignore[index, union-attr]
    assert "prior/push-t-mix/v1" in json.dumps(listed["damaged"])
    assert "warning:" in result.stderr and "is damaged" in result.stderr
