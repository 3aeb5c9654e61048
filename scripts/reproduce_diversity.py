"""Reproduces results/diversity.md: every method on the four Push datasets and Kitchen,
three seeds.

Runs the ``didi`` commands themselves (each one is written down with the results):

    fetch-data D                       (pusht-human from the local copy when present)
    train-prior --dataset dataset/D                      -> prior/D      (diffusion)
    train-prior --dataset dataset/D --set model=vae      -> prior/D-vae
    train-skills --prior prior/D     --set method=didi|kmeans-di|single --seed S
    train-skills --prior prior/D-vae --set method=vae-di|vae-di-fixed   --seed S
    train-skills --prior prior/D --set method=diffuser --set guide=skills/D-didi-sS
    evaluate <every skills artifact of D>               -> comparison/D

then writes a section per dataset run (its table, mean ± std over seeds; the commit, the
machine and the time it took; its commands) into results/diversity.md, keeping the
sections of datasets it did not run, and copies each comparison's figures next to it.
K is the number of scripted strategies (4 for Push, the 7 subtasks for Kitchen) unless
--skills says otherwise. The priors are trained once per dataset;
the seeds are those of the skill stage. Finished artifacts are kept, so a rerun after an
interruption skips them and resumes the run that was cut.

    python scripts/reproduce_diversity.py --store runs/diversity
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from runner import ROOT, Job, Runner, commit, gpu

from didi_cli.eval.compare import Group, compare
from didi_cli.eval.evaluate import EvalConfig
from didi_cli.eval.metrics import SKILL_FEATURE_SPACE
from didi_cli.store import Store

DATASETS = ("push-t-mix", "push-f-mix", "push-7-mix", "pusht-human", "kitchen-mix")
SKILLS = {"kitchen-mix": 7}  # K per dataset: its strategies (Push: 4)
# a shipped train-skills config per dataset, for every method (Push: the defaults)
CONFIGS = {"kitchen-mix": "kitchen"}
PUSHT_HUMAN = ROOT.parent / "shared" / "datasets" / "pusht_cchi_v7_replay.zarr"
METHODS = ("didi", "kmeans-di", "vae-di", "vae-di-fixed", "diffuser", "single")
COLUMNS = (
    ("diversity", "diversity"),
    ("skill_diversity", "skill diversity"),
    ("multimodality", "multimodality"),
    ("discriminability", "discriminability"),
    ("in_distribution_ratio", "in-distribution ratio"),
    ("mode_coverage", "strategies covered"),
    ("success_rate", "rollout success"),
)
# Kitchen's closed loop: tasks, not Push's coverage
KITCHEN_COLUMNS = (
    *COLUMNS[:-1],
    ("kitchen_main_tasks", "main tasks (of 7)"),
    ("tasks_per_episode", "tasks an episode"),
    ("executed_discriminability", "executed discriminability"),
)
RATIO_LIMIT = 1.5  # a diverse method that left the data behind does not count


def fetch_job(dataset: str) -> Job:
    source = (
        ("--from", str(PUSHT_HUMAN)) if dataset == "pusht-human" and PUSHT_HUMAN.exists() else ()
    )
    return Job("dataset", dataset, ("fetch-data", dataset, *source))


def prior_jobs(dataset: str, steps: int) -> list[Job]:
    common = ("train-prior", "--dataset", f"dataset/{dataset}", "--steps", str(steps))
    return [
        Job("prior", dataset, (*common, "--name", dataset)),
        Job("prior", f"{dataset}-vae", (*common, "--name", f"{dataset}-vae", "--set", "model=vae")),
    ]


def skill_job(dataset: str, method: str, seed: int, steps: int, skills: int, plans: int) -> Job:
    name = f"{dataset}-{method}-s{seed}"
    prior = f"prior/{dataset}-vae" if method.startswith("vae-di") else f"prior/{dataset}"
    args = ["train-skills", "--prior", prior, "--name", name, "--seed", str(seed)]
    args += ["--skills", str(skills), "--steps", str(steps), "--set", f"method={method}"]
    if dataset in CONFIGS:
        args += ["--config", CONFIGS[dataset]]
    if method == "diffuser":
        args += ["--set", f"guide=skills/{dataset}-didi-s{seed}"]
        args += ["--set", f"planner.plans={plans}"]
    return Job("skills", name, tuple(args))


def skills_of(dataset: str, asked: int | None) -> int:
    return asked if asked is not None else SKILLS.get(dataset, 4)


def fmt(mean: float | None, std: float | None) -> str:
    return "-" if mean is None else f"{mean:.2f} ± {std or 0.0:.2f}"


@dataclass(frozen=True)
class Row:
    """One method's line of a comparison: means and spreads over its seeds."""

    method: str
    mean: dict[str, float]
    std: dict[str, float]


def verdict(rows: list[Row]) -> str:
    """Is DIDI's mean diversity ahead of every other method's, and is DIDI in the data?"""
    didi = next((r for r in rows if r.method == "didi"), None)
    if didi is None:
        return "no DIDI run"
    behind = [
        r.method for r in rows if r is not didi and r.mean["diversity"] >= didi.mean["diversity"]
    ]
    ratio = didi.mean.get("in_distribution_ratio", float("inf"))
    where = "within" if ratio <= RATIO_LIMIT else "beyond"
    ahead = (
        f"DIDI behind {', '.join(behind)} on diversity"
        if behind
        else "DIDI ahead of every baseline on diversity"
    )
    return f"{ahead}; its in-distribution ratio {ratio:.2f} is {where} {RATIO_LIMIT}x"


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--store", type=Path, default=Path("runs/diversity"))
    parser.add_argument("--out", type=Path, default=ROOT / "results")
    parser.add_argument("--datasets", nargs="+", default=list(DATASETS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument(
        "--skills", type=int, default=None, help="K (default: the dataset's strategies)"
    )
    parser.add_argument("--prior-steps", type=int, default=3000)
    parser.add_argument("--skill-steps", type=int, default=1500)
    parser.add_argument("--plans", type=int, default=8, help="the Diffuser planner's batch")
    parser.add_argument("--jobs", type=int, default=2, help="commands run at once")
    args = parser.parse_args()
    started = time.time()
    runner = Runner(args.store.resolve(), args.jobs)
    timings = {"data": runner.stage([fetch_job(d) for d in args.datasets])}
    timings["priors"] = runner.stage(
        [j for d in args.datasets for j in prior_jobs(d, args.prior_steps)]
    )

    def skills(methods: Sequence[str]) -> list[Job]:
        return [
            skill_job(d, m, s, args.skill_steps, skills_of(d, args.skills), args.plans)
            for d in args.datasets
            for s in args.seeds
            for m in methods
        ]

    timings["skills"] = runner.stage(skills([m for m in METHODS if m != "diffuser"]))
    timings["diffuser"] = runner.stage(skills(["diffuser"]))  # guided by the DIDI runs
    evaluated = time.time()

    def evaluate_method(job: tuple[str, str]) -> dict[str, Any]:
        # one comparison per dataset and method, so that the evaluations run args.jobs at a
        # time; no videos: the report shows figures, and a Kitchen video takes minutes
        dataset, method = job
        runs = [f"skills/{dataset}-{method}-s{s}" for s in args.seeds]
        return runner.output("evaluate", *runs, "--set", "video=none")

    jobs = [(d, m) for d in args.datasets for m in METHODS]
    with ThreadPoolExecutor(args.jobs) as pool:
        done = dict(zip(jobs, pool.map(evaluate_method, jobs), strict=True))
    comparisons = {d: [done[(d, m)] for m in METHODS] for d in args.datasets}
    timings["evaluation"] = time.time() - evaluated
    write_report(args, runner, comparisons, timings, time.time() - started)


def write_report(
    args: argparse.Namespace,
    runner: Runner,
    comparisons: dict[str, list[dict[str, Any]]],
    timings: dict[str, float],
    total: float,
) -> None:
    figures = args.out / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    report = args.out / "diversity.md"
    header, sections = read_sections(report) if report.exists() else (HEADER, {})
    run = (
        f"Command: `python scripts/{Path(__file__).name} {' '.join(sys.argv[1:])}`, didi at"
        f" commit {commit()}; {platform.machine()}, {os.cpu_count()} CPU cores, {gpu()};"
        f" {args.jobs} commands at a time. The run took {total / 60:.0f} min ("
        + ", ".join(f"{k} {v / 60:.1f} min" for k, v in timings.items())
        + f"). Seeds {', '.join(map(str, args.seeds))} (of the skill stage; one prior per"
        f" dataset, {args.prior_steps} steps), {args.skill_steps} steps per skill run, the"
        f" Diffuser planner with {args.plans} plans."
    )
    for dataset, results in comparisons.items():
        rows = [
            Row(g.method, g.mean, g.std)
            for result in results
            for g in regroup(runner.store, result["evaluations"])
        ]
        first = runner.store / ref_path(str(results[0]["evaluations"][0]))
        data_div = json.loads(first.read_text())["metrics"]["data_diversity"]
        columns = KITCHEN_COLUMNS if dataset in SKILLS else COLUMNS
        lines = [
            f"{verdict(rows)}. The data's own diversity: {data_div:.2f}. K ="
            f" {skills_of(dataset, args.skills)}.",
            "",
            run,
            "",
            "| method | " + " | ".join(label for _, label in columns) + " |",
            "|---" * (len(columns) + 1) + "|",
        ]
        for r in rows:
            cells = [fmt(r.mean.get(k), r.std.get(k)) for k, _ in columns]
            lines.append(f"| {r.method} | " + " | ".join(cells) + " |")
        # each method's plans from shared starts (its comparison's grid), and what DIDI's
        # first run did in closed loop (its evaluation's figure)
        pngs = [
            (f"{method}-{png.name}", png)
            for method, result in zip(METHODS, results, strict=True)
            for png in sorted(Path(str(result["figure"])).parent.glob("skills-*.png"))
        ]
        didi_eval = runner.store / ref_path(str(results[0]["evaluations"][0]))
        pngs += [(f"didi-s{args.seeds[0]}-skills.png", didi_eval.parent / "skills.png")]
        for name, png in pngs:
            if png.is_file():
                target = figures / f"diversity-{dataset}-{name}"
                shutil.copy(png, target)
                lines += ["", f"![{Path(name).stem}](figures/{target.name})"]
        mine = [c for c in runner.commands if f"{dataset}" in c]
        lines += ["", "Commands:", "", "```", *mine, "```", ""]
        sections[dataset] = "\n".join(lines)
    report.write_text(compose(header, sections))
    print(f"wrote {report} in {total / 60:.1f} min")


HEADER = f"""# Diversity of the skills: DIDI against its baselines

Each dataset's section says the command, commit, machine and time that produced it.
Evaluated from {EvalConfig().samples} initial states of held-out episodes (`didi evaluate`'s
defaults); features: the displacement of each state from the first, every 4th step, in
units of the data's standard deviation. diversity: mean distance between random pairs of
generated segments (Action2Motion); skill diversity: between the K skills from one state;
discriminability: a linear (logistic) classifier trained fresh on generated segments,
scored on held-out start states, reading {SKILL_FEATURE_SPACE.format(stride=4)};
in-distribution ratio: distance to the nearest real segment, over the data's own (<= 1.5
counts as in the data); strategies covered (labelled mixtures only, labels read in
evaluation only): the share of the scripted strategies some skill follows from at least
half the start states. Kitchen's closed loop: main tasks, the distinct tasks that are the
main task of some skill whose episodes complete it at least half the time (the env's own
completion check); tasks an episode, the tasks a closed-loop episode completes.
"""


def regroup(store: Path, evaluations: Sequence[str]) -> list[Group]:
    """The groups of a comparison, from its evaluations' own metrics: the metrics compared
    now, whichever didi version wrote the comparison."""
    st = Store(store)
    pairs = []
    for ref in evaluations:
        evaluation = st.resolve(ref)
        skills = next(p.ref for p in evaluation.manifest.parents if p.role == "skills")
        pairs.append((st.resolve(skills), evaluation.manifest.metrics))
    return compare(pairs)


def compose(header: str, sections: dict[str, str]) -> str:
    """The report: the header, then each section; an older run's list of every command
    ("## Commands") stays last."""
    ordered = dict(sections)
    if "Commands" in ordered:
        ordered["Commands"] = ordered.pop("Commands")
    body = [header.rstrip(), ""]
    for name, text in ordered.items():
        body += [f"## {name}", "", text.strip(), ""]
    return "\n".join(body)


def read_sections(report: Path) -> tuple[str, dict[str, str]]:
    """(the text before the first section, each "## NAME" section's text by NAME)."""
    header, *parts = report.read_text().split("\n## ")
    sections = {}
    for part in parts:
        name, _, text = part.partition("\n")
        sections[name.strip()] = text
    return header, sections


def ref_path(ref: str) -> Path:
    """kind/name@vN -> kind/name/vN/manifest.json inside the store."""
    name, _, version = ref.partition("@")
    return Path(name) / version / "manifest.json"


if __name__ == "__main__":
    main()
