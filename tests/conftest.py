"""Shared fixtures: small datasets in every supported format, and an in-process CLI runner."""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import pytest

from didi_cli.cli import main

SHARED_PUSHT = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "pusht_cchi_v7_replay.zarr"


@dataclass
class Result:
    code: int
    stdout: str
    stderr: str

    def json(self) -> dict[str, object]:
        lines = [ln for ln in self.stdout.splitlines() if ln.strip()]
        assert len(lines) == 1, f"expected exactly one JSON line on stdout, got {self.stdout!r}"
        obj = json.loads(lines[0])
        assert isinstance(obj, dict)
        return obj


@pytest.fixture
def store(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    root = tmp_path / "store"
    monkeypatch.setenv("DIDI_STORE", str(root))
    return root


@pytest.fixture
def didi(capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> Callable[..., Result]:
    """Runs the real entry point in-process: didi("fetch-data", "x", stdin="...")."""

    def run(*args: str, stdin: str | None = None) -> Result:
        capsys.readouterr()
        monkeypatch.setattr(sys, "argv", ["didi", *args])
        if stdin is not None:
            import io

            monkeypatch.setattr(sys, "stdin", io.StringIO(stdin))
        code = 0
        try:
            main()
        except SystemExit as exc:
            code = int(exc.code or 0)
        out, err = capsys.readouterr()
        return Result(code, out, err)

    return run


def episode_arrays(lengths: list[int], obs_dim: int = 3, act_dim: int = 2, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    n = sum(lengths)
    ends = np.cumsum(lengths) - 1
    terminals = np.zeros(n, bool)
    timeouts = np.zeros(n, bool)
    terminals[ends[0]] = True
    timeouts[ends[1:]] = True
    return {
        "observations": rng.normal(size=(n, obs_dim)).astype(np.float32),
        "actions": rng.uniform(-1, 1, size=(n, act_dim)).astype(np.float32),
        "rewards": rng.normal(size=n).astype(np.float32),
        "terminals": terminals,
        "timeouts": timeouts,
    }


def write_d4rl(path: Path, arrays: dict[str, np.ndarray]) -> Path:
    with h5py.File(path, "w") as f:
        for key, value in arrays.items():
            f.create_dataset(key, data=value)
        f.create_dataset("next_observations", data=arrays["observations"])  # D4RL extras are ignored
    return path


@pytest.fixture
def d4rl_file(tmp_path: Path) -> Iterator[tuple[Path, dict[str, np.ndarray]]]:
    arrays = episode_arrays([5, 7, 4])
    yield write_d4rl(tmp_path / "toy-d4rl.hdf5", arrays), arrays


def write_minari(root: Path, arrays: dict[str, np.ndarray]) -> Path:
    """A Minari dataset directory made from flat arrays (T+1 observations per episode)."""
    data = root / "data"
    data.mkdir(parents=True)
    ends = np.flatnonzero(arrays["terminals"] | arrays["timeouts"]) + 1
    starts = np.concatenate([[0], ends[:-1]])
    with h5py.File(data / "main_data.hdf5", "w") as f:
        for i, (s, e) in enumerate(zip(starts, ends, strict=True)):
            g = f.create_group(f"episode_{i}")
            obs = arrays["observations"][s:e]
            g.create_dataset("observations", data=np.concatenate([obs, obs[-1:] + 1.0]))
            g.create_dataset("actions", data=arrays["actions"][s:e])
            g.create_dataset("rewards", data=arrays["rewards"][s:e])
            g.create_dataset("terminations", data=arrays["terminals"][s:e])
            g.create_dataset("truncations", data=arrays["timeouts"][s:e])
    (data / "metadata.json").write_text(json.dumps({"dataset_id": "test/toy/expert-v0"}))
    return root


def write_zarr(path: Path, state: np.ndarray, action: np.ndarray, episode_ends: np.ndarray) -> Path:
    import zarr

    group = zarr.open_group(str(path), mode="w", zarr_format=2)
    group.create_array("data/state", data=state)
    group.create_array("data/action", data=action)
    group.create_array("meta/episode_ends", data=episode_ends)
    return path


def store_files(root: Path) -> dict[str, bytes]:
    """Every file under the store with its bytes: 'store unchanged' means this is equal."""
    if not root.exists():
        return {}
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}
