"""Shared fixtures: small datasets in every supported format, and an in-process CLI runner."""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from didi_cli.cli import main
from helpers import TINY_PRIOR, episode_arrays, write_d4rl

try:  # the pymunk-6 compatibility run in CI tests the envs without torch
    import torch

    torch.set_num_threads(1)  # test models are tiny: extra threads only add contention
except ImportError:
    pass


@pytest.fixture(autouse=True, scope="session")
def _private_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """didi remembers verified files in a cache; the tests keep theirs out of the home."""
    old = os.environ.get("DIDI_CACHE")
    os.environ["DIDI_CACHE"] = str(tmp_path_factory.mktemp("didi-cache"))
    yield
    if old is None:
        del os.environ["DIDI_CACHE"]
    else:
        os.environ["DIDI_CACHE"] = old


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
def didi(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> Callable[..., Result]:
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


@pytest.fixture
def d4rl_file(tmp_path: Path) -> Iterator[tuple[Path, dict[str, np.ndarray]]]:
    arrays = episode_arrays([5, 7, 4])
    yield write_d4rl(tmp_path / "toy-d4rl.hdf5", arrays), arrays


@pytest.fixture
def prior(didi: Callable[..., Result], store: Path) -> str:
    """A tiny prior on 8 generated push-t-mix episodes: prior/push-t-mix@v1."""
    data = didi("fetch-data", "push-t-mix", "--set", "episodes=8", "--json")
    assert data.code == 0, data.stderr
    trained = didi(
        "train-prior", "--dataset", "-", "--steps", "10", "--json", *TINY_PRIOR, stdin=data.stdout
    )
    assert trained.code == 0, trained.stderr
    return str(trained.json()["artifact"])
