"""Latency of ``Skills.act`` (one policy forward pass, the executor, normalisation and the
copy back to the host), after a warm-up, at one or more batch sizes.

    python benchmarks/act_latency.py                       # a default-size policy, untrained
    python benchmarks/act_latency.py --shapes authors --batch 1 64 --device cuda
    python benchmarks/act_latency.py --skills skills/NAME --store artifacts

Prints one JSON line per batch size: the median and p90 over many calls (wall clock), the
device and the thread count. Untrained skills time like trained ones of the same shapes
(``--shapes``: benchmarks/train_speed.py's, Push at didi's defaults or the authors').
"""

from __future__ import annotations

import argparse
import json
import time
from typing import TYPE_CHECKING

import numpy as np
import torch

if TYPE_CHECKING:
    from didi_cli.skills import Skills
    from train_speed import Shape


def untrained_skills(shape: Shape, device: str) -> Skills:
    """Skills of ``shape`` (a train_speed.Shape) at didi's default settings: the skill U-Net
    and the inverse-dynamics executor, as a trained artifact acts."""
    from didi_cli.models.skills import InverseDynamics, SkillPolicy
    from didi_cli.skills import Skills
    from didi_cli.skills.config import SkillConfig

    c = SkillConfig()
    policy = SkillPolicy(
        shape.obs_dim, shape.act_dim, num_skills=c.skills, horizon=shape.horizon,
        channels=c.channels, dim_mults=shape.dim_mults, residual=c.policy_residual,
    )  # fmt: skip
    lookahead = max(1, min(c.idm_lookahead, shape.horizon - 2))  # as train-skills records it
    executor = InverseDynamics(shape.obs_dim, shape.act_dim, lookahead)
    return Skills(policy, executor, device=device)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--skills", help="a skills artifact; default: an untrained policy of --shapes"
    )
    parser.add_argument("--store", default=None)
    parser.add_argument("--shapes", default="default", choices=["default", "authors"])
    parser.add_argument("--batch", type=int, nargs="+", default=[1], help="states per call")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--calls", type=int, default=1000)
    parser.add_argument("--warmup", type=int, default=50, help="untimed calls first")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.skills:
        from didi_cli import load_skills

        skills = load_skills(args.skills, store=args.store, device=args.device)
        label, shapes = args.skills, "artifact"
    else:
        from train_speed import shapes as shape_sets  # beside this file

        skills, shapes = untrained_skills(shape_sets()[args.shapes], args.device), args.shapes
        label = f"untrained {args.shapes}-size skills (obs {skills.obs_dim}, act {skills.act_dim})"
    rng = np.random.default_rng(0)
    for batch in args.batch:
        obs = rng.uniform(0, 512, (batch, skills.obs_dim)).astype(np.float32)
        for _ in range(args.warmup):
            skills.act(obs, 0)
        times = []
        for _ in range(args.calls):
            t = time.perf_counter()
            skills.act(obs, 0)  # returns numpy: the device is synchronised inside
            times.append(time.perf_counter() - t)
        ms = np.asarray(times) * 1e3
        row = {
            "bench": "act",
            "policy": label,
            "shapes": shapes,
            "batch": batch,
            "device": args.device,
            "calls": args.calls,
            "threads": args.threads,
            "median_ms": round(float(np.median(ms)), 3),
            "p90_ms": round(float(np.percentile(ms, 90)), 3),
        }
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
