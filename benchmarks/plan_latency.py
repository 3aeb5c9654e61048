"""Per-action latency: DIDI's ``act`` (one forward pass) against the Diffuser planner over
the same skills artifact's own prior (guided DDIM, a batch of plans), both in one process,
batch 1, on CPU (or --device cuda).

    python benchmarks/plan_latency.py --skills skills/NAME --store artifacts
    python benchmarks/plan_latency.py --skills skills/NAME --write results/inference.md
    python benchmarks/plan_latency.py --shapes authors --device cuda    # untrained networks

Prints one JSON object (median and p90 per side and the ratio of medians); --write also
writes it as a Markdown report with the command and the machine. Without --skills both
sides are untrained networks of --shapes (benchmarks/train_speed.py's) at didi's default
settings: they cost what trained ones of the same shapes cost.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

if TYPE_CHECKING:
    from didi_cli.skills import Skills
    from didi_cli.skills.config import PlannerConfig
    from didi_cli.skills.planner import DiffuserPlanner


def timed(fn: Callable[[], object], calls: int, warmup: int) -> np.ndarray:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(calls):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return np.asarray(out) * 1e3


def untrained(name: str, settings: PlannerConfig, device: str) -> tuple[Skills, DiffuserPlanner]:
    """(skills, planner) of untrained networks of shapes ``name``, at didi's defaults: the
    planner over a prior of the skills' shapes, guided by a discriminator, executing
    through the skills' executor, as ``load_planner`` builds it from an artifact."""
    from act_latency import untrained_skills  # beside this file
    from didi_cli.models.diffusion import DiffusionPrior, PriorConfig
    from didi_cli.models.skills import Discriminator
    from didi_cli.skills.config import SkillConfig
    from didi_cli.skills.planner import DiffuserPlanner
    from train_speed import shapes

    shape, c = shapes()[name], SkillConfig()
    skills = untrained_skills(shape, device)
    prior_config = PriorConfig(horizon=shape.horizon, dim_mults=shape.dim_mults)
    prior = DiffusionPrior(shape.obs_dim, shape.act_dim, prior_config)
    disc = Discriminator(
        shape.obs_dim, shape.horizon, c.skills, c.disc_hidden, with_start=c.disc_start,
        act_dim=shape.act_dim, with_actions=c.disc_actions, feature=c.disc_feature,
    )  # fmt: skip
    planner = DiffuserPlanner(
        prior, disc, c.skills, settings, executor=skills.executor, device=device
    )
    return skills, planner


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--skills", help="a DIDI skills artifact; default: untrained, --shapes")
    parser.add_argument("--store", default=None)
    parser.add_argument("--shapes", default="default", choices=["default", "authors"])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--act-calls", type=int, default=300)
    parser.add_argument("--plan-calls", type=int, default=10)
    parser.add_argument("--plans", type=int, default=64)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--write", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    from didi_cli.skills import load_planner, load_skill_library
    from didi_cli.skills.config import PlannerConfig
    from didi_cli.store import Store

    settings = PlannerConfig(plans=args.plans, steps=args.steps)
    if args.skills:
        store = Store(args.store)
        skills = load_skill_library(store.resolve(args.skills), device=args.device)
        planner = load_planner(store, store.resolve(args.skills), settings, device=args.device)
        label = skills.artifact.ref if skills.artifact is not None else args.skills
        shapes = "artifact"
    else:
        skills, planner = untrained(args.shapes, settings, args.device)
        label, shapes = f"untrained {args.shapes}-size", args.shapes
    obs = np.random.default_rng(0).uniform(100, 400, skills.obs_dim).astype(np.float32)
    act_ms = timed(lambda: skills.act(obs, 0), args.act_calls, warmup=30)
    plan_ms = timed(lambda: planner.act(obs, 0), args.plan_calls, warmup=1)
    params = sum(p.numel() for p in planner.prior.parameters())
    report = {
        "bench": "plan",
        "skills": label,
        "shapes": shapes,
        "device": args.device,
        "threads": args.threads,
        "prior_parameters": params,
        "policy_parameters": sum(p.numel() for p in skills.policy.parameters()),
        "planner": {"plans": args.plans, "steps": args.steps, "guide_steps": settings.guide_steps},
        "act_median_ms": round(float(np.median(act_ms)), 3),
        "act_p90_ms": round(float(np.percentile(act_ms, 90)), 3),
        "plan_median_ms": round(float(np.median(plan_ms)), 1),
        "plan_p90_ms": round(float(np.percentile(plan_ms, 90)), 1),
        "ratio_of_medians": round(float(np.median(plan_ms) / np.median(act_ms)), 1),
    }
    print(json.dumps(report))
    if args.write:
        machine = (
            f"{platform.machine()}, {os.cpu_count()} CPU cores, "
            f"{torch.get_num_threads()} torch thread(s), "
            f"torch {torch.__version__}"
        )
        args.write.write_text(
            "# Per-action latency: DIDI act against the Diffuser planner\n\n"
            f"Command: `python benchmarks/{Path(__file__).name} {' '.join(sys.argv[1:])}`\n\n"
            f"Machine: {machine}, device {args.device}.\n\n"
            "| | median ms | p90 ms | calls |\n|---|---|---|---|\n"
            "| DIDI `act` (one policy forward pass and the executor) | "
            f"{report['act_median_ms']} | "
            f"{report['act_p90_ms']} | {args.act_calls} |\n"
            f"| Diffuser planner ({args.plans} plans, {args.steps} guided DDIM steps) | "
            f"{report['plan_median_ms']} | {report['plan_p90_ms']} | {args.plan_calls} |\n\n"
            f"Ratio of medians: **{report['ratio_of_medians']}x**. Both sides at batch 1, in one "
            f"process; the planner samples with the skills artifact's own prior "
            f"({params:,} parameters) and is guided by its discriminator.\n"
        )


if __name__ == "__main__":
    main()
