"""The default pipeline on every dataset of the discovery suite; writes results/discovery.md.

For each dataset D (the synthetic ``suite-*`` mixtures, the Push mixtures and, on request,
halfcheetah-mix), each seed S and K in {strategies, 2 x strategies}, it runs the commands
a user would, at the defaults (nothing tuned to D):

    fetch-data D [--seed G]                        (G: a generator seed no tuning used)
    train-prior --dataset dataset/D                -> prior/D
    train-skills --prior prior/D --skills K --seed S --name D-kK-sS
    evaluate skills/D-kK-sS --starts initial --episodes 0

and reports per run: strategies covered (a skill follows a strategy when at least half of
its segments are that strategy's), mean purity, held-out discriminability, in-distribution
ratio and training time, then per dataset whether the issue's must-shows hold (every
strategy covered in at least 2 of 3 seeds, mean purity >= 0.8, discriminability >= 0.9,
ratio <= 1.5). Each evaluation's figure (every skill's segments from shared starts) is
copied beside the report. Finished artifacts are kept: a rerun skips them.

    python scripts/discovery_suite.py --store runs/discovery
    python scripts/discovery_suite.py --fresh-seed 9001 --store runs/discovery-fresh
    python scripts/discovery_suite.py --quick --datasets suite-goals   # a smoke run
"""

from __future__ import annotations

import argparse
import platform
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from runner import ROOT, Job, Runner, commit

SUITE = ("suite-goals", "suite-paths", "suite-cycles", "suite-speeds", "suite-highdim",
         "suite-uneven", "push-t-mix", "push-f-mix", "push-7-mix")  # fmt: skip
MUST = {"coverage_seeds": 2, "purity": 0.8, "discriminability": 0.9, "ratio": 1.5}


@dataclass
class Run:
    dataset: str
    skills: int
    seed: int
    metrics: dict[str, float]
    seconds: float
    figure: Path | None


def strategies(runner: Runner, dataset: str) -> int:
    """How many strategies the dataset's labels name (evaluation only)."""
    manifest = runner.output("show", f"dataset/{dataset}")["manifest"]
    labels = manifest.get("info", {}).get("eval_labels", {})
    names = labels.get("names") or []
    if not names:
        raise SystemExit(f"dataset/{dataset} has no strategy labels: it cannot be scored")
    return len(names)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--store", type=Path, default=Path("runs/discovery"))
    parser.add_argument("--out", type=Path, default=ROOT / "results")
    parser.add_argument("--datasets", nargs="+", default=list(SUITE))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument(
        "--fresh-seed", type=int, default=None, help="generator seed of fresh variants"
    )
    parser.add_argument("--jobs", type=int, default=2, help="commands run at once")
    parser.add_argument("--quick", action="store_true", help="few steps: checks the plumbing")
    args = parser.parse_args()
    runner = Runner(args.store, args.jobs)
    steps = ("--steps", "20") if args.quick else ()
    bank = ("--set", "bank_states=64", "--set", "idm_steps=50") if args.quick else ()
    began = time.time()
    fetch = [
        Job("dataset", d, ("fetch-data", d, *(("--seed", str(args.fresh_seed))
                                              if args.fresh_seed is not None else ())))
        for d in args.datasets
    ]  # fmt: skip
    runner.stage(fetch)
    runner.stage([Job("prior", d, ("train-prior", "--dataset", f"dataset/{d}", *steps))
                  for d in args.datasets])  # fmt: skip
    plan: list[tuple[str, int, int]] = []
    for d in args.datasets:
        n = strategies(runner, d)
        plan += [(d, k, s) for k in (n, 2 * n) for s in args.seeds]
    name = {p: f"{p[0]}-k{p[1]}-s{p[2]}" for p in plan}
    runner.stage([
        Job("skills", name[p], ("train-skills", "--prior", f"prior/{p[0]}", "--skills",
                                str(p[1]), "--seed", str(p[2]), "--name", name[p], *steps,
                                *bank))
        for p in plan
    ])  # fmt: skip
    runs = []
    for p in plan:
        report = runner.output("evaluate", f"skills/{name[p]}", "--starts", "initial",
                               "--episodes", "0")  # fmt: skip
        shown = runner.output("show", f"skills/{name[p]}")["manifest"]
        seconds = float(shown.get("info", {}).get("train_seconds", float("nan")))
        figure = Path(report["figure"]) if report.get("figure") else None
        runs.append(Run(p[0], p[1], p[2], report["metrics"], seconds, figure))
    write_report(args, runs, time.time() - began, runner.commands)


def verdict(runs: list[Run]) -> dict[str, Any]:
    """The must-shows over one dataset's runs at one K."""
    full = sum(r.metrics.get("mode_coverage", 0.0) >= 1.0 for r in runs)
    mean = {key: sum(r.metrics.get(key, float("nan")) for r in runs) / max(len(runs), 1)
            for key in ("mode_purity", "discriminability", "in_distribution_ratio")}  # fmt: skip
    ok = (
        full >= MUST["coverage_seeds"]
        and mean["mode_purity"] >= MUST["purity"]
        and mean["discriminability"] >= MUST["discriminability"]
        and mean["in_distribution_ratio"] <= MUST["ratio"]
    )
    return {"full_coverage_seeds": full, "seeds": len(runs), **mean, "ok": ok}


def write_report(
    args: argparse.Namespace, runs: list[Run], seconds: float, commands: list[str]
) -> None:
    out = args.out
    figures = out / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    note = " (--quick: few steps, not a result)" if args.quick else ""
    if args.fresh_seed is not None:
        note += f" Fresh generator seed {args.fresh_seed}."
    lines = [
        "# Discovery on the suite: the default pipeline on data nobody tuned it on",
        "",
        f"Command: `python scripts/discovery_suite.py {' '.join(_given(args))}` at "
        f"{commit()}; {platform.machine()}, {args.jobs} command(s) at a time, "
        f"{seconds / 60:.1f} min in all.{note}",
        "",
        "| dataset | K | seed | strategies covered | purity | discriminability | "
        "in-distribution ratio | training s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        m = r.metrics
        lines.append(
            f"| {r.dataset} | {r.skills} | {r.seed} | {m.get('mode_coverage', float('nan')):.2f} "
            f"| {m.get('mode_purity', float('nan')):.2f} "
            f"| {m.get('discriminability', float('nan')):.3f} "
            f"| {m.get('in_distribution_ratio', float('nan')):.2f} | {r.seconds:.0f} |"
        )
    lines += [
        "",
        "## Must-shows per dataset and K",
        "",
        "| dataset | K | seeds covering every strategy | mean purity | mean discriminability "
        "| mean ratio | holds |",
        "|---|---|---|---|---|---|---|",
    ]
    for dataset in dict.fromkeys(r.dataset for r in runs):
        for k in dict.fromkeys(r.skills for r in runs if r.dataset == dataset):
            v = verdict([r for r in runs if (r.dataset, r.skills) == (dataset, k)])
            lines.append(
                f"| {dataset} | {k} | {v['full_coverage_seeds']} of {v['seeds']} "
                f"| {v['mode_purity']:.2f} | {v['discriminability']:.3f} "
                f"| {v['in_distribution_ratio']:.2f} | {'yes' if v['ok'] else 'no'} |"
            )
    for r in runs:  # one figure per dataset: its first run at K = strategies
        first = min((x for x in runs if x.dataset == r.dataset), key=lambda x: (x.skills, x.seed))
        if r is first and r.figure is not None and r.figure.is_file():
            target = figures / f"discovery-{r.dataset}.png"
            shutil.copyfile(r.figure, target)
            lines += ["", f"![{r.dataset}](figures/{target.name})"]
    lines += ["", "## Commands", "", *(f"    {c}" for c in commands), ""]
    name = "discovery-quick.md" if args.quick else "discovery.md"
    (out / name).write_text("\n".join(lines))
    print(out / name)


def _given(args: argparse.Namespace) -> list[str]:
    given = ["--store", str(args.store)]
    if args.datasets != list(SUITE):
        given += ["--datasets", *args.datasets]
    if args.fresh_seed is not None:
        given += ["--fresh-seed", str(args.fresh_seed)]
    if args.quick:
        given.append("--quick")
    return given


if __name__ == "__main__":
    main()
