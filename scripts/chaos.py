"""Kills training with SIGKILL at random moments and checks that ``--resume`` recovers it.

Rounds of ``train-prior`` and ``train-skills``: each round trains one run of each under a
fresh name, killing its process (kill -9) at a random moment, or as soon as it writes a
checkpoint, or as soon as it starts to publish, then runs the same command with
``--resume`` until it finishes. At the end of a round the published weights must be
bit-identical to an uninterrupted run of the same seed, the metrics curve must hold
exactly the reference's rows (none missing, none repeated), and ``didi show --verify``
must pass on every artifact. Rounds go on until ``--kills`` kills have been made.

    python scripts/chaos.py --kills 50            # the full harness (about 15 min here)
    python scripts/chaos.py --kills 4 --quick     # the short version the tests run

Prints one JSON object: kills (by moment), resumes, clean resumes, rounds, identical
rounds; exits 1 when any round differs or any resume failed.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

TINY = ("horizon=8", "channels=8", "dim_mults=[1, 2]", "diffusion_steps=10", "batch_size=16")
SKILLS = ("channels=8", "dim_mults=[1, 2]", "disc_hidden=16", "batch_size=16",
          "bank_states=64", "idm_steps=50")  # fmt: skip
MOMENTS = ("random", "checkpoint", "publish")


@dataclass
class Tally:
    kills: Counter[str] = field(default_factory=Counter)
    resumes: int = 0
    clean_resumes: int = 0
    rounds: int = 0
    identical: int = 0
    problems: list[str] = field(default_factory=list)


def _sets(pairs: tuple[str, ...]) -> list[str]:
    return [arg for pair in pairs for arg in ("--set", pair)]


def _command(kind: str, name: str, steps: int, every: int) -> list[str]:
    if kind == "prior":
        return ["train-prior", "--dataset", "dataset/push-t-mix", "--name", name,
                "--steps", str(steps), *_sets((*TINY, f"checkpoint_every={every}",
                                               f"val_every={every * 2}"))]  # fmt: skip
    return ["train-skills", "--prior", "prior/reference", "--name", name, "--steps", str(steps),
            *_sets((*SKILLS, f"checkpoint_every={every}", f"val_every={every * 2}"))]  # fmt: skip


def _didi(store: Path, args: list[str]) -> subprocess.Popen[str]:
    # one thread, pinned: the runs do not contend for the cores, and every run (killed,
    # resumed or uninterrupted) splits its reductions alike, whatever the load
    env = {**os.environ, "DIDI_STORE": str(store), "OMP_NUM_THREADS": "1", "DIDI_THREADS": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "didi_cli", *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip


def _run(store: Path, args: list[str]) -> str:
    proc = _didi(store, args)
    out, err = proc.communicate()
    if proc.returncode != 0:
        raise SystemExit(f"didi {' '.join(args)} failed ({proc.returncode}): {err.strip()}")
    return out


def _watch(proc: subprocess.Popen[str], moment: str, run: Path, staging: Path,
           after: float) -> bool:  # fmt: skip
    """Kills ``proc`` at ``moment``; True when it was killed, False when it ended first."""
    began = time.monotonic()
    while proc.poll() is None:
        now = time.monotonic() - began
        hit = (
            now >= after
            if moment == "random"
            else (run / "checkpoint.tmp").exists()
            if moment == "checkpoint"
            else staging.is_dir()
            and any(p.name.startswith(f"{proc.pid}-") for p in staging.iterdir())
        )
        if hit:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
            return True
        time.sleep(0.0005 if moment != "random" else 0.002)
    return False


def _chaos_run(store: Path, kind: str, name: str, steps: int, every: int, budget: int,
               duration: float, rng: random.Random, tally: Tally) -> None:  # fmt: skip
    """Runs one command to completion through up to ``budget`` kills."""
    args = _command(kind, name, steps, every)
    run = store / ".runs" / f"{kind}-{name}"
    first = True
    killed = 0
    while True:
        proc = _didi(store, args if first else [*args, "--resume"])
        if not first:
            tally.resumes += 1
        moment = MOMENTS[rng.randrange(len(MOMENTS))] if killed < budget else "none"
        after = rng.uniform(0.2, duration)
        if moment != "none" and _watch(proc, moment, run, store / ".staging", after):
            tally.kills[moment] += 1
            killed += 1
            if not first:
                tally.clean_resumes += 1  # it ran until we killed it
            first = False
            continue
        _, err = proc.communicate()
        if proc.returncode == 0:
            if not first:
                tally.clean_resumes += 1
            return
        tally.problems.append(f"{kind} {name}: exit {proc.returncode}: {err.strip()[-300:]}")
        return


def _state(path: Path) -> dict[str, Any]:
    import torch

    return torch.load(path, map_location="cpu", weights_only=True)


def _same_weights(a: Path, b: Path) -> bool:
    import torch

    first, second = _state(a), _state(b)
    return first.keys() == second.keys() and all(torch.equal(first[k], second[k]) for k in first)


def _rows(path: Path) -> list[tuple[str, ...]]:
    lines = path.read_text().splitlines()[1:]
    return [tuple(line.split(",")) for line in lines]


def _compare(store: Path, kind: str, name: str, reference: str, tally: Tally) -> None:
    mine, theirs = store / kind / name / "v1", store / kind / reference / "v1"
    if not (mine / "manifest.json").is_file():
        tally.problems.append(f"{kind}/{name}: nothing published")
        return
    published = json.loads((mine / "manifest.json").read_text())
    if len([v for v in (store / kind / name).iterdir() if v.name.startswith("v")]) != 1:
        tally.problems.append(f"{kind}/{name}: published more than once")
        return
    weights = [f for f in published["files"] if f.endswith(".pt")]
    same = all(_same_weights(mine / f, theirs / f) for f in weights)
    rows, expected = _rows(mine / "metrics.csv"), _rows(theirs / "metrics.csv")
    steps = [(r[0], r[1]) for r in rows]
    if not same:
        tally.problems.append(f"{kind}/{name}: weights differ from {kind}/{reference}")
    elif rows != expected or len(set(steps)) != len(steps):
        tally.problems.append(f"{kind}/{name}: metrics curve differs (gap or repeat)")
    else:
        tally.identical += 1


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=50)
    parser.add_argument("--quick", action="store_true", help="fewer steps (the tests' form)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--store", type=Path, default=None, help="scratch store (default: temp)")
    args = parser.parse_args()
    rng = random.Random(args.seed)
    prior_steps, skills_steps, every = (60, 40, 10) if args.quick else (400, 200, 25)
    with tempfile.TemporaryDirectory(prefix="didi-chaos-") as tmp:
        store = args.store or Path(tmp) / "store"
        _run(store, ["fetch-data", "push-t-mix", "--set", "episodes=8"])
        timings = {}
        for kind, steps in (("prior", prior_steps), ("skills", skills_steps)):
            began = time.monotonic()
            _run(store, _command(kind, "reference", steps, every))
            timings[kind] = time.monotonic() - began
        tally = Tally()
        per_round = max(1, min(6, args.kills // 2))
        while sum(tally.kills.values()) < args.kills and not tally.problems:
            tally.rounds += 1
            for kind, steps in (("prior", prior_steps), ("skills", skills_steps)):
                name = f"chaos-{tally.rounds}"
                left = args.kills - sum(tally.kills.values())
                _chaos_run(store, kind, name, steps, every, min(per_round, max(left, 0)),
                           timings[kind], rng, tally)  # fmt: skip
                _compare(store, kind, name, "reference", tally)
        for manifest in sorted(store.glob("*/*/v*/manifest.json")):
            ref = str(manifest.parent)
            proc = _didi(store, ["show", ref, "--verify"])
            _, err = proc.communicate()
            if proc.returncode != 0:
                tally.problems.append(f"show --verify {ref}: {err.strip()}")
    report = {
        "kills": sum(tally.kills.values()),
        "kills_by_moment": dict(tally.kills),
        "resumes": tally.resumes,
        "clean_resumes": tally.clean_resumes,
        "rounds": tally.rounds,
        "runs_compared": 2 * tally.rounds,
        "identical_runs": tally.identical,
        "reference_seconds": {k: round(v, 1) for k, v in timings.items()},
        "problems": tally.problems,
    }
    print(json.dumps(report, indent=1))
    sys.exit(1 if tally.problems or tally.identical != 2 * tally.rounds else 0)


if __name__ == "__main__":
    main()
