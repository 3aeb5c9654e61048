"""Latency of ``Skills.act`` at batch 1 on CPU: one network forward pass plus normalisation.

    python benchmarks/act_latency.py                       # a default-size policy, untrained
    python benchmarks/act_latency.py --skills skills/NAME --store artifacts

Prints the median and p90 over many calls (after a warm-up) and the thread count.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--skills", help="a skills artifact; default: an untrained default-size policy"
    )
    parser.add_argument("--store", default=None)
    parser.add_argument("--calls", type=int, default=1000)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.skills:
        from didi_cli import load_skills

        skills = load_skills(args.skills, store=args.store)
        act, obs_dim, label = skills.act, skills.obs_dim, args.skills
    else:
        from didi_cli.models.diffusion import PriorConfig
        from didi_cli.models.skills import SkillPolicy
        from didi_cli.skills.config import SkillConfig

        c, p = SkillConfig(), PriorConfig()
        policy = SkillPolicy(
            5, 2, num_skills=c.skills, horizon=p.horizon, channels=c.channels, dim_mults=c.dim_mults
        ).eval()
        z = torch.eye(c.skills)[:1]

        @torch.no_grad()
        def act(obs: np.ndarray, skill: int = 0) -> np.ndarray:
            o = torch.as_tensor(obs, dtype=torch.float32)[None]
            seg = policy.normalizer.unnormalize(policy(policy.normalize_state(o), z))
            return seg[0, 0, 5:].numpy()

        obs_dim, label = 5, "untrained default-size policy (Push: obs 5, act 2)"
    obs = np.random.default_rng(0).uniform(0, 512, obs_dim).astype(np.float32)
    for _ in range(50):
        act(obs, 0)
    times = []
    for _ in range(args.calls):
        t = time.perf_counter()
        act(obs, 0)
        times.append(time.perf_counter() - t)
    ms = np.asarray(times) * 1e3
    print(
        json.dumps(
            {
                "policy": label,
                "calls": args.calls,
                "threads": args.threads,
                "median_ms": round(float(np.median(ms)), 3),
                "p90_ms": round(float(np.percentile(ms, 90)), 3),
            }
        )
    )


if __name__ == "__main__":
    main()
