"""The chaos harness, short: a few kill -9 during training, each run resumed to the same
weights and metrics as an uninterrupted run."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "chaos.py"


def test_killed_runs_resume_to_identical_results(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, str(SCRIPT), "--kills", "4", "--quick", "--store", str(tmp_path / "s")],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    report = json.loads(done.stdout)
    assert done.returncode == 0, (report, done.stderr)
    assert report["kills"] >= 4 and report["problems"] == []
    assert report["clean_resumes"] == report["resumes"] >= 4
    assert report["identical_runs"] == report["runs_compared"] == 2 * report["rounds"]
