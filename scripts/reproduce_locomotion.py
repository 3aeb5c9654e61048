"""Reproduces results/locomotion.md: reward-guided DIDI skills on MuJoCo locomotion data
next to the reward-guided single policy and the Diffuser planner.

For each dataset (the built-in halfcheetah-mix by default, plus every D4RL or Minari
locomotion dataset already in the store), the ``didi`` commands themselves:

    fetch-data D                                   (generated datasets only)
    train-prior --dataset dataset/D --set horizon=H                  -> prior/D
    train-skills --prior prior/D --skills 3 --config locomotion --set reward_weight=W
                                                                    -> skills/D-didi
    train-skills --prior prior/D --set method=single --config locomotion
                 --set reward_weight=W                              -> skills/D-single
    train-skills --prior prior/D --set method=diffuser --set guide=skills/D-didi
                 --set planner.reward_weight=W                      -> skills/D-diffuser
    evaluate skills/D-didi skills/D-single skills/D-diffuser (closed loop, up to 1000 steps)

then the table: per skill, the mean return and D4RL normalised score (± standard error
over episodes), and the diversity of the closed-loop episodes in the torso-path space,
against the dataset's own median episode return. Finished artifacts are kept, so a rerun
after an interruption skips them and resumes the run that was cut.

    python scripts/reproduce_locomotion.py --store runs/locomotion
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

from runner import ROOT, Job, Runner, commit, gpu

BUILT_IN = ("halfcheetah-mix",)
LOCOMOTION = ("halfcheetah", "hopper", "walker2d")


def present(store: Path) -> list[str]:
    """Locomotion datasets already imported into the store (D4RL, Minari, built-in)."""
    root = store / "dataset"
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if p.name.startswith(LOCOMOTION))


def skill_name(dataset: str, method: str, seed: int) -> str:
    return f"{dataset}-{method}-s{seed}"


def skill_args(dataset: str, method: str, seed: int, a: argparse.Namespace) -> tuple[str, ...]:
    name = skill_name(dataset, method, seed)
    args = ["train-skills", "--prior", f"prior/{dataset}", "--name", name, "--seed", str(seed)]
    args += ["--steps", str(a.skill_steps), "--set", f"method={method}"]
    # the settings measured on locomotion (src/didi_cli/configs/locomotion.toml): the Push
    # defaults collapse halfcheetah's skills onto one walk
    args += ["--config", "locomotion", "--set", f"reward_weight={a.reward_weight}"]
    if method == "didi":
        args += ["--skills", str(a.skills)]
    elif method == "diffuser":  # DIDI's prior, guided by its discriminator and reward model
        guide = skill_name(dataset, "didi", seed)
        args = ["train-skills", "--prior", f"prior/{dataset}", "--name", name]
        args += ["--set", "method=diffuser", "--set", f"guide=skills/{guide}"]
        args += ["--set", f"planner.plans={a.plans}", "--set", f"planner.steps={a.plan_steps}"]
        args += ["--set", f"planner.reward_weight={a.reward_weight}"]
    return tuple(args)


def skill_rows(method: str, out: dict[str, Any]) -> list[str]:
    return [
        f"| {method} | {p['skill']} | {p['return']:.0f} ± {p['return_se']:.0f}"
        f" | {p['normalized_score']:.1f} ± {p['normalized_score_se']:.1f}"
        f" | {p['distance']:.0f} | {p['upside_down']:.1f} | {p['fell']:.1f}"
        f" | {p.get('rollout_mode', '-')} |"
        for p in out["per_skill"]
    ]


def diversity_row(method: str, out: dict[str, Any]) -> str:
    m = out["metrics"]
    div = m.get("rollout_diversity")
    cell = "-" if div is None else f"{div:.1f} ± {m.get('rollout_diversity_ci95', 0.0):.1f}"
    return f"| {method} | {cell} | {m.get('normalized_score_mean', float('nan')):.1f} |"


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--store", type=Path, default=Path("runs/locomotion"))
    parser.add_argument("--out", type=Path, default=ROOT / "results")
    parser.add_argument("--datasets", nargs="*", default=None, help="default: built-in + present")
    parser.add_argument("--horizon", type=int, default=16)
    parser.add_argument("--prior-steps", type=int, default=4000)
    parser.add_argument("--skill-steps", type=int, default=1500)
    parser.add_argument("--skills", type=int, default=3)
    parser.add_argument("--reward-weight", type=float, default=0.3)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--planner-episodes", type=int, default=2)
    parser.add_argument("--plans", type=int, default=8)
    parser.add_argument("--plan-steps", type=int, default=5)
    parser.add_argument("--jobs", type=int, default=2)
    a = parser.parse_args()
    started = time.time()
    store = a.store.resolve()
    runner = Runner(store, a.jobs)
    datasets = a.datasets or sorted({*BUILT_IN, *present(store)})
    runner.stage([Job("dataset", d, ("fetch-data", d)) for d in datasets if d in BUILT_IN])
    prior = ("--set", f"horizon={a.horizon}", "--steps", str(a.prior_steps))
    runner.stage(
        [Job("prior", d, ("train-prior", "--dataset", f"dataset/{d}", *prior)) for d in datasets]
    )
    runs = [(d, m, seed) for d in datasets for seed in range(a.seeds) for m in ("didi", "single")]
    runs += [(d, "diffuser", 0) for d in datasets]  # the planner is slow: one seed
    for stage in (runs[: -len(datasets)], runs[-len(datasets) :]):
        runner.stage([Job("skills", skill_name(*r), skill_args(*r, a)) for r in stage])
    trained = time.time() - started
    lines = [
        "# Reward-guided skills on MuJoCo locomotion",
        "",
        f"Command: `python scripts/{Path(__file__).name} {' '.join(sys.argv[1:])}`",
        "",
        f"Code: didi at commit {commit()}.",
        "",
        "Each skill runs closed loop (re-plan every step, first action executed) from the"
        " dataset's initial states, up to 1000 steps, stopping at termination: mean return and"
        " D4RL normalised score ± standard error over episodes; distance: metres the torso"
        " travelled; on its back: the share of episodes that end with the torso upside down (a"
        " flipped cheetah stops moving); fell: the share the env ended early. Diversity: mean"
        " distance between two episodes of any skills, in the"
        " torso-path space (x and height at 21 points over the shortest episode: every 50th"
        " step of 1000-step episodes; metres), ± its 95% interval over"
        " repeats. behaviour: the labelled dataset behaviour whose mean forward velocity is"
        " nearest the skill's episodes' (evaluation labels; training never reads them).",
        "",
    ]
    verdicts = []
    for d in datasets:
        refs = [f"skills/{skill_name(*r)}" for r in runs if r[0] == d]
        outs = {}
        for ref in refs:
            sets = ["--set", f"planner_episodes={a.planner_episodes}", "--set", "clip_steps=0"]
            outs[ref] = runner.output("evaluate", ref, "--episodes", str(a.episodes), *sets)
        manifest = runner.output("show", f"dataset/{d}")["manifest"]
        median = float(manifest["metrics"]["return_median"])
        score_median = manifest["metrics"].get("normalized_score_median")
        lines += [
            f"## {d}",
            "",
            f"Dataset: {int(manifest['metrics']['episodes'])} episodes, median return"
            f" {median:.0f} (normalised {score_median}).",
            "",
            "| run | skill | return | normalised score | distance (m) | on its back | fell |"
            " behaviour |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for ref in refs:
            lines += skill_rows(ref.removeprefix(f"skills/{d}-"), outs[ref])
        lines += ["", "| run | diversity | mean normalised score |", "|---|---|---|"]
        lines += [diversity_row(ref.removeprefix(f"skills/{d}-"), outs[ref]) for ref in refs]
        lines.append("")
        for seed in range(a.seeds):
            didi = outs[f"skills/{skill_name(d, 'didi', seed)}"]
            single = outs[f"skills/{skill_name(d, 'single', seed)}"]
            above = [p["return"] >= median for p in didi["per_skill"]]
            sm = single["metrics"]
            bar = sm.get("rollout_diversity", 0.0) + sm.get("rollout_diversity_ci95", 0.0)
            more = didi["metrics"].get("rollout_diversity", 0.0) > bar
            verdicts.append(
                f"- {d}, seed {seed}: {sum(above)} of {len(above)} DIDI skills reach the"
                f" dataset's median return; DIDI is {'more' if more else 'not measurably more'}"
                " diverse than the single reward-guided policy of the same seed."
            )
    total = time.time() - started
    machine = (
        f"Machine: {platform.machine()}, {os.cpu_count()} CPU cores, {gpu()}; {a.jobs}"
        f" commands at a time. Took {total / 60:.0f} min (training {trained / 60:.0f} min)."
    )
    lines = [*lines[:2], machine, "", *verdicts, "", *lines[2:]]
    lines += ["## Commands", "", "```", *runner.commands, "```", ""]
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "locomotion.md").write_text("\n".join(lines))
    print(f"wrote {a.out / 'locomotion.md'} in {total / 60:.1f} min")


if __name__ == "__main__":
    main()
