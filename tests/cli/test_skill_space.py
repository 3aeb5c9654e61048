"""didi stitch and didi interpolate on tiny skills, end to end through the CLI."""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from pathlib import Path

import pytest

from conftest import Result, copy_trained
from didi_cli.store import Store

Didi = Callable[..., Result]


@pytest.fixture
def skills(trained: Path, store: Path) -> str:
    copy_trained(trained, store, ("dataset", "prior", "skills"))
    return "skills/push-t-mix"


def test_stitch_reports_each_stretch_and_draws_it(didi: Didi, store: Path, skills: str) -> None:
    out = didi(
        "stitch", skills, "--schedule", "0:12,2:12,0:12", "--episodes", "2", "--json",
        "--set", "reference_episodes=3",
    )  # fmt: skip
    assert out.code == 0, out.stderr
    report = out.json()
    assert report["artifact"] == "stitch/push-t-mix@v1"
    assert len(report["episodes"]) == 2
    for episode in report["episodes"]:
        assert [s["skill"] for s in episode["stretches"]] == [0, 2, 0]
        assert [j["step"] for j in episode["switches"]] == [12, 24] or episode["success"]
    metrics = report["metrics"]
    assert 0.0 <= metrics["stretches_matched"] <= 1.0
    assert metrics["breakdowns"] == sum(bool(e["breakdown"]) for e in report["episodes"])
    clean = [
        not e["breakdown"] and all(s["matched"] for s in e["stretches"] if s["reached"])
        for e in report["episodes"]
    ]
    assert metrics["episodes_clean"] == sum(clean) / len(clean)
    files = Store(store).resolve(report["artifact"]).manifest.files
    mp4 = importlib.util.find_spec("imageio_ffmpeg") is not None  # else a GIF, said on stderr
    video = "stitch.mp4" if mp4 else "stitch.gif"
    assert {"stitch.png", video, "report.json"} <= set(files)
    head = Path(report["video"]).read_bytes()[:8]
    assert head[4:8] == b"ftyp" if mp4 else head[:6] == b"GIF89a"


@pytest.mark.parametrize(
    ("schedule", "message"),
    [
        ("0:40,x:3", "'x:3' is not SKILL:STEPS"),
        ("0:40,5:40", "skill 5 is out of range"),
        ("0:200,1:200", "episodes end at 300"),
        ("0:40,1:4", "too short to recognise"),
    ],
)
def test_bad_schedules_fail_in_one_line(
    didi: Didi, store: Path, skills: str, schedule: str, message: str
) -> None:
    out = didi("stitch", skills, "--schedule", schedule)
    assert out.code == 2 and message in out.stderr
    assert "Traceback" not in out.stderr
    assert Store(store).versions("stitch", "push-t-mix") == []


def test_interpolate_ranks_the_outcomes_against_alpha(didi: Didi, store: Path, skills: str) -> None:
    out = didi(
        "interpolate", skills, "--from", "0", "--to", "2", "--steps", "3", "--episodes", "2",
        "--set", "max_steps=10", "--json",
    )  # fmt: skip
    assert out.code == 0, out.stderr
    report = out.json()
    assert report["alphas"] == [0.0, 0.5, 1.0]
    assert len(report["progress"]) == 3 and report["progress"][0] == [0.0, 0.0]
    # a rank where the two skills end apart somewhere, a warning where they do not
    assert ("rank_correlation" in report["metrics"]) != ("warning" in report["notes"])
    assert Path(report["figure"]).stat().st_size > 1000
    same = didi("interpolate", skills, "--from", "1", "--to", "1")
    assert same.code == 2 and "the same skill" in same.stderr
