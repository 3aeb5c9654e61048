"""Writes results/closed_loop.md: how the skills of every method act in closed loop.

For each dataset and each method (a name and the ``train-skills`` settings it adds), for
each seed: ``fetch-data``, ``train-prior`` (one per dataset), ``train-skills``, then
``didi evaluate --episodes N`` from the env's own seeded reset (seeds 0..N-1, the same for
every method), and a table of the closed-loop numbers (mean ± std over seeds) with each
run's training time. Finished artifacts are kept, so a rerun skips them.

    python scripts/closed_loop.py --store runs/closed-loop
    python scripts/closed_loop.py --datasets pusht-human --methods imitation --seeds 0
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from runner import ROOT, Job, Runner, commit, gpu

DATASETS = ("pusht-human", "push-t-mix", "push-f-mix", "push-7-mix")
PUSHT_HUMAN = ROOT.parent / "shared" / "datasets" / "pusht_cchi_v7_replay.zarr"
# name -> (train-skills arguments, evaluate settings)
METHODS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "didi": ((), ()),
    "didi-replan-1": ((), ("replan_every=1",)),  # a plan every step, as before whole plans
    "didi-reward": (("--set", "reward_weight=10"), ()),  # the goal-coverage reward's target
    "single": (("--set", "method=single"), ()),
    "imitation": (("--config", "imitation"), ()),  # the mixture imitation that acts
}
COLUMNS = (
    ("max_reward_mean", "mean max reward"),
    ("max_reward_min_skill", "worst skill"),
    ("success_rate", "success"),
    ("stalled_share", "stalled"),
    ("executed_discriminability", "executed discriminability"),
    ("rollout_mode_coverage", "strategies in closed loop"),
    ("rollout_in_distribution_ratio", "executed in-distribution ratio"),
)


def skills_name(dataset: str, method: str, seed: int) -> str:
    # methods that differ only in how they are evaluated share their trained skills
    trained_as = next(m for m, (train, _) in METHODS.items() if train == METHODS[method][0])
    return f"{dataset}-{trained_as}-s{seed}"


def jobs(dataset: str, method: str, seed: int, skills: int, steps: int | None) -> Job:
    extra, _ = METHODS[method]
    name = skills_name(dataset, method, seed)
    args = ["train-skills", "--prior", f"prior/{dataset}", "--name", name]
    args += ["--seed", str(seed), "--skills", str(skills)]
    if steps:
        args += ["--steps", str(steps)]
    args += extra
    return Job("skills", name, tuple(args))


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--store", type=Path, default=Path("runs/closed-loop"))
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "closed_loop.md")
    parser.add_argument("--datasets", nargs="+", default=list(DATASETS))
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--skills", type=int, default=4)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--prior-steps", type=int, default=3000)
    parser.add_argument("--skill-steps", type=int, default=None, help="default: each method's")
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    started = time.time()
    runner = Runner(args.store.resolve(), args.jobs)
    fetch = []
    for d in args.datasets:
        source = ("--from", str(PUSHT_HUMAN)) if d == "pusht-human" and PUSHT_HUMAN.exists() else ()
        fetch.append(Job("dataset", d, ("fetch-data", d, *source)))
    runner.stage(fetch)
    prior = ("train-prior", "--steps", str(args.prior_steps), "--dataset")
    runner.stage([Job("prior", d, (*prior, f"dataset/{d}", "--name", d)) for d in args.datasets])
    wanted = {(d, m, s) for d in args.datasets for m in args.methods for s in args.seeds}
    runner.stage(
        sorted({jobs(d, m, s, args.skills, args.skill_steps) for d, m, s in wanted}, key=str)
    )
    results: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for d, m, s in sorted(wanted):
        name = skills_name(d, m, s)
        sets = [a for e in METHODS[m][1] for a in ("--set", e)]
        out = runner.output("evaluate", f"skills/{name}", "--episodes", str(args.episodes), *sets)
        manifest = json.loads((runner.store / "skills" / name / "v1" / "manifest.json").read_text())
        out["train_seconds"] = manifest["info"]["train_seconds"]
        results.setdefault((d, m), []).append(out)
    write(args, runner, results, time.time() - started)


def _cell(runs: list[dict[str, Any]], key: str) -> str:
    values = [r["metrics"][key] for r in runs if key in r["metrics"]]
    if not values:
        return "-"
    spread = f" ± {np.std(values, ddof=1):.2f}" if len(values) > 1 else ""
    return f"{np.mean(values):.2f}{spread}"


def write(
    args: argparse.Namespace,
    runner: Runner,
    results: dict[tuple[str, str], list[dict[str, Any]]],
    total: float,
) -> None:
    lines = [
        "# Closed loop: how the skills act",
        "",
        f"Command: `python scripts/{Path(__file__).name} {' '.join(sys.argv[1:])}`",
        "",
        f"Code: didi at commit {commit()}. Machine: {platform.machine()}, {os.cpu_count()} CPU"
        f" cores, {gpu()}; {args.jobs} commands at a time; took {total / 60:.0f} min.",
        "",
        f"{args.episodes} episodes per skill of at most 300 steps from the env's own seeded"
        " reset (seeds 0..N-1, the same for every method), in the dataset's env (pusht-human:"
        " didi/PushT-legacy-v0, the physics that recorded it). Mean max reward: the best step"
        " reward clip(coverage / 0.95, 0, 1) of each episode, averaged; success: coverage"
        " 0.95; stalled: unsolved, the agent moved under 5 px over the last 50 steps;"
        " executed discriminability: held-out accuracy of a fresh linear classifier on"
        " 32-step windows of the executed states (chance 1/K). Mean ± std over seeds"
        f" {', '.join(map(str, args.seeds))}.",
        "",
        "Methods: " + "; ".join(
            f"`{m}`: train-skills {' '.join(METHODS[m][0]) or 'defaults'}"
            + (f" --steps {args.skill_steps}" if args.skill_steps else "")
            + (f", evaluated with {', '.join(METHODS[m][1])}" if METHODS[m][1] else "")
            for m in args.methods
        ) + ".",
        "",
        "| dataset | method | " + " | ".join(c for _, c in COLUMNS) + " | train s |",
        "|---" * (len(COLUMNS) + 3) + "|",
    ]  # fmt: skip
    for (d, m), runs in sorted(results.items()):
        seconds = np.mean([r["train_seconds"] for r in runs])
        cells = " | ".join(_cell(runs, k) for k, _ in COLUMNS)
        lines.append(f"| {d} | {m} | {cells} | {seconds:.0f} |")
    lines += ["", "Commands:", "", *[f"    {c}" for c in runner.commands], ""]
    args.out.write_text("\n".join(lines))
    print(args.out)


if __name__ == "__main__":
    main()
