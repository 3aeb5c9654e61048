"""Closed-loop rollout speed by how the envs are stepped: ``rollout(..., vector=...)``.

    python benchmarks/rollout_vector.py [--episodes 16 50] [--steps 300] [--repeats 3]
    python benchmarks/rollout_vector.py --skills skills/push-t-mix \\
        --store tests/fixtures/store-cc6398e

"none" steps one env per episode in a loop (in this process), "sync" goes through
Gymnasium's SyncVectorEnv, "async" through its AsyncVectorEnv (one worker process per
episode, forked). Without --skills a random controller acts (uniform targets, seeded),
so the time is the env's. Prints per mode the median wall time and the median CPU time
of this process and its workers together (user + system; async's workers are counted
once they exit, at close), and checks that every mode gives the same episodes.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from typing import Any, cast, get_args

import numpy as np
import numpy.typing as npt

from didi_cli.eval.rollout import Rollouts, VectorMode, rollout


class RandomTargets:
    """A Planning behaviour whose plans are uniform random targets in the Push workspace;
    a fresh one with the same seed plans the same sequence."""

    obs_dim, horizon, execute, history = 5, 8, 8, 1

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def plan_batch(self, obs: Any, skill: Any, past: Any = None) -> npt.NDArray[np.float32]:
        plan = np.zeros((len(obs), self.horizon, self.obs_dim + 2), np.float32)
        plan[:, :, self.obs_dim :] = self.rng.uniform(0.0, 512.0, (len(obs), self.horizon, 2))
        return plan


def cpu_seconds() -> float:
    """User + system seconds of this process and of its children that have exited."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def timed(make_behaviour: Any, args: argparse.Namespace, episodes: int, mode: str) -> Any:
    wall, cpu = time.perf_counter(), cpu_seconds()
    run = rollout(
        make_behaviour(),
        0,
        args.env,
        episodes=episodes,
        max_steps=args.steps,
        seed=args.seed,
        vector=cast(VectorMode, mode),
    )
    return run, time.perf_counter() - wall, cpu_seconds() - cpu


def same(a: Rollouts, b: Rollouts) -> bool:
    return all(
        np.array_equal(getattr(a, f), getattr(b, f))
        for f in ("observations", "actions", "rewards", "lengths", "success")
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        epilog=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--env", default="didi/PushT-v0")
    parser.add_argument("--episodes", type=int, nargs="+", default=[16, 50])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--modes", nargs="+", default=list(get_args(VectorMode)))
    parser.add_argument("--skills", help="a skills artifact acts instead of random targets")
    parser.add_argument("--store", default=None)
    args = parser.parse_args(argv)
    if args.skills:
        import torch

        from didi_cli import load_skills

        torch.set_num_threads(1)  # the envs' time is what differs between the modes
        skills = load_skills(args.skills, store=args.store)

        def make_behaviour() -> Any:
            torch.manual_seed(args.seed)  # a planner that samples plans the same each run
            return skills

        label = args.skills
    else:

        def make_behaviour() -> Any:
            return RandomTargets(args.seed)

        label = "random targets"
    print(f"{args.env}, {args.steps} steps, {label}, {os.cpu_count()} CPUs, {args.repeats} runs")
    differ = False
    for episodes in args.episodes:
        first: Rollouts | None = None
        for mode in args.modes:
            runs = [timed(make_behaviour, args, episodes, mode) for _ in range(args.repeats)]
            wall = statistics.median(r[1] for r in runs)
            cpu = statistics.median(r[2] for r in runs)
            first = first or runs[0][0]
            agree = all(same(first, r[0]) for r in runs)
            differ |= not agree
            print(
                f"{episodes:3d} episodes  {mode:5s}  wall {wall:6.2f} s  cpu {cpu:6.2f} s"
                f"  {episodes * args.steps / wall:8,.0f} env steps/s"
                f"{'' if agree else '  EPISODES DIFFER'}"
            )
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
