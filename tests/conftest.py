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
from helpers import TINY_PRIOR, TINY_SKILLS, episode_arrays, write_d4rl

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


def run_cli(*args: str, stdin: str | None = None) -> Result:
    """The real entry point in-process, outside any test (for session fixtures)."""
    import contextlib
    import io

    out, err = io.StringIO(), io.StringIO()
    code = 0
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(sys, "argv", ["didi", *args])
        if stdin is not None:
            patch.setattr(sys, "stdin", io.StringIO(stdin))
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                main()
            except SystemExit as exc:
                code = int(exc.code or 0)
    return Result(code, out.getvalue(), err.getvalue())


@pytest.fixture(scope="session")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A store trained once per session: dataset/push-t-mix@v1 (8 generated episodes),
    prior/push-t-mix@v1 (tiny, 10 steps) and skills/push-t-mix@v1 (3 tiny skills, 4 steps).
    Copy it (``copy_trained``) before changing anything in it."""
    root = tmp_path_factory.mktemp("trained") / "store"
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("DIDI_STORE", str(root))
        data = run_cli("fetch-data", "push-t-mix", "--set", "episodes=8", "--json")
        assert data.code == 0, data.stderr
        prior = run_cli("train-prior", "--dataset", "-", "--steps", "10", "--json",
                        *TINY_PRIOR, stdin=data.stdout)  # fmt: skip
        assert prior.code == 0, prior.stderr
        skills = run_cli("train-skills", "--prior", "prior/push-t-mix", "--skills", "3",
                         "--steps", "4", *TINY_SKILLS)  # fmt: skip
        assert skills.code == 0, skills.stderr
    return root


def copy_trained(trained: Path, store: Path, kinds: tuple[str, ...]) -> None:
    """Copies the session's artifacts of ``kinds`` into ``store``."""
    import shutil

    for kind in kinds:
        shutil.copytree(trained / kind, store / kind, dirs_exist_ok=True)


@pytest.fixture
def prior(trained: Path, store: Path) -> str:
    """A tiny prior on 8 generated push-t-mix episodes: prior/push-t-mix@v1 (with its
    dataset) in this test's store."""
    copy_trained(trained, store, ("dataset", "prior"))
    return "prior/push-t-mix@v1"
