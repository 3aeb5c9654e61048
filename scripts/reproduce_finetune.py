"""Reproduces results/finetune.md: the paper's Table 2 on Push with obstacles.

For each shape (T, F, 7): a DIDI skill library and a single policy (behaviour cloning)
on the shape's push-mix data, taken from the diversity run's store when it holds them
(seed 0) and trained otherwise; then on the shape's 50 downstream tasks

    didi finetune skills/push-X-mix-single-s0 --task push-x --mode rl --episodes 10|50
    didi finetune skills/push-X-mix-didi-s0   --task push-x --mode rl --episodes 10|50
    ... --mode il --demos 1|5

and the table: success rate, single policy -> DIDI (z only), as the paper lays it out.

    python scripts/reproduce_finetune.py --store runs/diversity
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from runner import ROOT, Job, Runner, commit, gpu

SHAPES = {"T": "push-t", "F": "push-f", "7": "push-7"}
CELLS = (("rl", 10), ("rl", 50), ("il", 1), ("il", 5))


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--store", type=Path, default=Path("runs/diversity"))
    parser.add_argument("--out", type=Path, default=ROOT / "results")
    parser.add_argument("--tasks", type=int, default=50)
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    started = time.time()
    runner = Runner(args.store.resolve(), args.jobs)
    prepare: list[list[Job]] = [[], [], []]  # data, priors, skills: each stage needs the last
    for task in SHAPES.values():
        data = f"{task}-mix"
        prepare[0].append(Job("dataset", data, ("fetch-data", data)))
        prepare[1].append(Job("prior", data, ("train-prior", "--dataset", f"dataset/{data}")))
        for method in ("didi", "single"):
            name = f"{data}-{method}-s0"
            train = ("train-skills", "--prior", f"prior/{data}", "--name", name, "--seed", "0")
            prepare[2].append(Job("skills", name, (*train, "--set", f"method={method}")))
    for stage in prepare:
        runner.stage(stage)
    prepared = time.time() - started
    jobs = []
    for task in SHAPES.values():
        for method in ("single", "didi"):
            for mode, n in CELLS:
                budget = ("--episodes" if mode == "rl" else "--demos", str(n))
                args_ = ["finetune", f"skills/{task}-mix-{method}-s0", "--task", task]
                args_ += ["--mode", mode, *budget, "--tasks", str(args.tasks)]
                jobs.append((task, method, mode, n, args_))
    results: dict[tuple[str, str, str, int], float] = {}

    def run(job: tuple[str, str, str, int, list[str]]) -> None:
        task, method, mode, n, cmd = job
        out = runner.output(*cmd)
        results[(task, method, mode, n)] = float(out["metrics"]["success_rate"])

    with ThreadPoolExecutor(args.jobs) as pool:
        list(pool.map(run, jobs))
    total = time.time() - started
    lines = [
        "# Fine-tuning on Push tasks with obstacles: single policy -> DIDI (z only)",
        "",
        f"Command: `python scripts/{Path(__file__).name} {' '.join(sys.argv[1:])}`",
        "",
        f"Code: didi at commit {commit()}.",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPU cores, {gpu()}; {args.jobs}"
        f" commands at a time. Took {total / 60:.0f} min (skills ready after"
        f" {prepared / 60:.0f} min).",
        "",
        f"Success rate over {args.tasks} tasks per shape (one fresh episode per task after"
        " tuning). Before the arrow: the single policy (behaviour cloning of all segments),"
        " all its parameters fine-tuned; after: DIDI's policy frozen, only z tuned. RL: a"
        " sparse success reward, 10 or 50 episodes per task; IL: 1 or 5 demonstrations of"
        " an expert that knows the obstacles. The tasks and both sides are described in"
        " `didi_cli/finetune/tasks.py` and `didi_cli/finetune/search.py`.",
        "",
        "| task | RL 10 episodes | RL 50 episodes | IL 1 demo | IL 5 demos |",
        "|---|---|---|---|---|",
    ]
    wins = 0
    for task in SHAPES.values():
        cells = []
        for mode, n in CELLS:
            single, didi = results[(task, "single", mode, n)], results[(task, "didi", mode, n)]
            wins += didi > single
            cells.append(f"{single:.2f} -> {didi:.2f}")
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"DIDI's z beats the fine-tuned single policy in {wins} of {len(SHAPES) * len(CELLS)}"
        " cells.",
        "",
        "## Commands",
        "",
        "```",
        *runner.commands,
        "```",
        "",
    ]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "finetune.md").write_text("\n".join(lines))
    print(f"wrote {args.out / 'finetune.md'} in {total / 60:.1f} min")


if __name__ == "__main__":
    main()
