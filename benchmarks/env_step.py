"""State-only stepping speed of each Push env on one CPU core.

Prints one line per env (median steps/s over a few repeats) and exits with status 1 when
any env is below the floor (2000 steps/s by default).

    python benchmarks/env_step.py [--steps 2000] [--repeats 5] [--floor 2000]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

from didi_cli.envs import PUSH_ENV_IDS, PushEnv


def steps_per_second(shape: str, steps: int, seed: int) -> float:
    env = PushEnv(shape)
    env.reset(seed=seed)
    # Random absolute targets: the agent sweeps the workspace and hits the block often.
    actions = np.random.default_rng(seed).uniform(0.0, 512.0, size=(steps, 2))
    start = time.perf_counter()
    for action in actions:
        env.step(action)
    return steps / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--floor", type=float, default=2000.0)
    args = parser.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):  # one core, as the floor is stated per core
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    slow = []
    for shape, env_id in PUSH_ENV_IDS.items():
        runs = [steps_per_second(shape, args.steps, seed) for seed in range(args.repeats)]
        median = statistics.median(runs)
        print(
            f"{env_id}: {median:,.0f} steps/s "
            f"(median of {args.repeats} x {args.steps} steps, min {min(runs):,.0f})"
        )
        if median < args.floor:
            slow.append(env_id)
    if slow:
        print(f"below {args.floor:,.0f} steps/s: {', '.join(slow)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
