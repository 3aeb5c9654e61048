"""Thread choice (runtime) and phase reporting (progress)."""

from __future__ import annotations

import io
import re
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

import pytest
from rich.console import Console

from didi_cli import progress
from didi_cli.cli.common import Bars
from didi_cli.errors import UsageError
from didi_cli.progress import Advance
from didi_cli.runtime import THREADS_ENV, available_cpus, thread_choice


def test_threads_come_from_the_option_then_the_environment_then_the_free_cpus(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv(THREADS_ENV, "3")
    assert thread_choice(5) == (5, "--threads")
    assert thread_choice(None) == (3, THREADS_ENV)
    monkeypatch.delenv(THREADS_ENV)
    monkeypatch.setattr("os.getloadavg", lambda: (0.0, 0.0, 0.0))
    assert thread_choice(None)[0] == available_cpus()  # idle: every CPU
    monkeypatch.setattr("os.getloadavg", lambda: (64.0, 0.0, 0.0))
    threads, why = thread_choice(None)
    assert threads == 1 and "load of 64.0" in why  # busy: one


@pytest.mark.parametrize("raw", ["x", "0", "-2"])
def test_a_bad_thread_count_is_refused(monkeypatch: pytest.MonkeyPatch, raw: str) -> None:
    monkeypatch.setenv(THREADS_ENV, raw)
    with pytest.raises(UsageError, match=THREADS_ENV):
        thread_choice(None)


def test_phases_reach_whoever_listens_and_nobody_otherwise() -> None:
    with progress.phase("quiet", 3) as advance:
        advance(1)  # nobody listens: nothing happens
    seen: list[tuple[str, int | None, int]] = []

    @contextmanager
    def display(description: str, total: int | None, unit: str) -> Iterator[Advance]:
        def advance(done: int, metrics: Mapping[str, float] | None = None) -> None:
            seen.append((description, total, done))

        yield advance

    previous = progress.listen(display)
    try:
        with progress.phase("bank", 4, unit="samples") as advance:
            advance(2)
            advance(4)
    finally:
        progress.listen(previous)
    assert seen == [("bank", 4, 2), ("bank", 4, 4)]


def test_a_bar_keeps_its_count_and_eta_at_80_columns_whatever_the_losses() -> None:
    out = io.StringIO()
    console = Console(file=out, width=80, force_terminal=True, color_system=None)
    losses = {f"loss/term_{i}": 0.123456 for i in range(6)}
    bars = Bars(console)
    with bars("train-skills", 1500, "steps") as outer, bars("prior samples", 64, "") as inner:
        outer(700, losses)  # a resumed run starts mid-way
        outer(710, losses)
        inner(32)
        console.file.flush()
        bars._live.refresh()  # type: ignore[union-attr]
    frames = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "\n", out.getvalue()).splitlines()
    drawn = [f for f in frames if "train-skills" in f]
    assert drawn and all(len(f) <= 80 for f in frames)
    assert "710/1500" in drawn[-1] and "term_0=0.123" in drawn[-1]
    assert any("32/64" in f for f in frames)


def test_a_resumed_run_takes_its_thread_count_unless_one_is_asked_for(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import torch

    from didi_cli.runtime import keep_threads, set_threads

    before = torch.get_num_threads()
    try:
        monkeypatch.delenv(THREADS_ENV, raising=False)
        monkeypatch.setattr("os.getloadavg", lambda: (64.0, 0.0, 0.0))
        assert set_threads(None) == 1  # chosen by the load
        keep_threads(2)
        assert torch.get_num_threads() == 2  # the run started with 2: resumed with 2
        set_threads(1)  # --threads 1
        keep_threads(2)
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


def test_doctor_says_the_threads_and_what_the_store_keeps(tmp_path: Path) -> None:
    from conftest import run_cli

    (tmp_path / ".banks").mkdir()
    (tmp_path / ".banks" / "kept.pt").write_bytes(b"x" * 2**20)
    out = run_cli("doctor", "--store", str(tmp_path), "--json")
    assert out.code == 0, out.stderr
    report = out.json()
    assert isinstance(report["threads"], int) and report["threads"] >= 1
    assert report["store_kept_mb"] == {".banks": 1.0}
