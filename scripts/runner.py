"""Runs didi commands for the reproduction scripts: a few at a time, finished ones skipped."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Job:
    kind: str  # the artifact it publishes: kind/name
    name: str
    args: tuple[str, ...]

    @property
    def ref(self) -> str:
        return f"{self.kind}/{self.name}"


class Runner:
    def __init__(self, store: Path, jobs: int) -> None:
        self.store, self.jobs = store, jobs
        self.logs = store / ".logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.commands: list[str] = []

    def done(self, job: Job) -> bool:
        base = self.store / job.kind / job.name
        return base.is_dir() and any((v / "manifest.json").is_file() for v in base.iterdir())

    def env(self) -> dict[str, str]:
        """The jobs share the cores: each gets its part of them."""
        threads = str(max(1, (os.cpu_count() or 1) // self.jobs))
        return {**os.environ, "OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads}

    def run(self, job: Job) -> None:
        args = list(job.args)
        if self.done(job):
            return
        if (self.store / ".runs" / f"{job.kind}-{job.name}").is_dir():
            args.append("--resume")  # a run cut by an interruption continues
        cmd = [sys.executable, "-m", "didi_cli", *args, "--store", str(self.store)]
        env = self.env()
        log = self.logs / f"{job.kind}-{job.name}.log"
        with log.open("w") as out:
            code = subprocess.run(cmd, stdout=out, stderr=subprocess.STDOUT, env=env).returncode
        if code != 0:
            tail = log.read_text().strip().splitlines()[-1:] or ["(no output)"]
            raise SystemExit(f"didi {' '.join(args[:3])} failed ({code}): {tail[0]}; log: {log}")

    def stage(self, jobs: Sequence[Job]) -> float:
        """Runs the jobs, ``self.jobs`` at a time; returns the seconds it took."""
        start = time.time()
        self.commands += [" ".join(("didi", *j.args)) for j in jobs]
        with ThreadPoolExecutor(self.jobs) as pool:
            list(pool.map(self.run, jobs))
        return time.time() - start

    def output(self, *args: str) -> dict[str, Any]:
        cmd = [sys.executable, "-m", "didi_cli", *args, "--store", str(self.store), "--json"]
        self.commands.append(" ".join(("didi", *args)))
        done = subprocess.run(cmd, capture_output=True, text=True, env=self.env())
        if done.returncode != 0:
            raise SystemExit(f"didi {' '.join(args[:2])} failed: {done.stderr.strip()}")
        result: dict[str, Any] = json.loads(done.stdout)
        return result


def commit() -> str:
    done = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT
    )
    return done.stdout.strip() or "unknown"


def gpu() -> str:
    """The GPU the commands could use, in words."""
    import torch

    return f"GPU {torch.cuda.get_device_name(0)}" if torch.cuda.is_available() else "no GPU"
