"""Does each skill carry on a push in closed loop? (results/tuning.md, "Fifth round")

From held-out episodes of a push-mix dataset, the state 60% of the way through (the push,
mostly), each skill runs closed loop for ``--steps`` steps; the table gives how far it
moves the block along the direction of the episode's own strategy (infos/mode, read for
this judgement only), per strategy, with the data's own continuation for scale.

    python scripts/push_continuation.py --store STORE skills/NAME [skills/OTHER ...]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from didi_cli.data.episodes import read_eval_labels
from didi_cli.data.generators.push_mix import STRATEGIES
from didi_cli.data.view import trained_on
from didi_cli.eval.rollout import require_simulator, rollout
from didi_cli.skills import open_behaviour
from didi_cli.store import Store


def _along(end: np.ndarray, starts: np.ndarray, mode: np.ndarray, directions: np.ndarray) -> str:
    """Mean block displacement along each episode's strategy, per strategy, as table cells."""
    moved = ((end[:, 2:4] - starts[:, 2:4]) * directions[mode]).sum(axis=1)
    return " | ".join(f"{moved[mode == m].mean():.0f}" for m in range(len(directions)))


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("skills", nargs="+")
    parser.add_argument("--store", type=Path, required=True)
    parser.add_argument("--episodes", type=int, default=64)
    parser.add_argument("--steps", type=int, default=60)
    args = parser.parse_args()
    torch.set_num_threads(1)
    store = Store(args.store)
    directions = np.array([d for _, d in STRATEGIES], dtype=np.float64)
    for ref in args.skills:
        artifact = store.resolve(ref)
        behaviour, view = open_behaviour(store, artifact), trained_on(store, artifact)
        labels = read_eval_labels(
            store.resolve(str(artifact.manifest.config["dataset"])).file("data.h5")
        )
        if labels is None:
            raise SystemExit(f"{ref}: its dataset has no infos/mode labels")
        env_id = require_simulator(view.env_id, ref, "closed loop needs a simulator")
        ep, ids = view.episodes, view.val_ids[: args.episodes]
        first, last = ep.episode_starts[ids], ep.episode_ends[ids]
        rows = (first + 0.6 * (last - first)).astype(int)
        mode, starts = labels.mode[rows], ep.observations[rows]
        names = labels.names

        ahead = ep.observations[np.minimum(rows + args.steps, last - 1)]
        print(f"\n{ref} (act_by {artifact.manifest.config.get('act_by', 'plan')}), px along")
        print("| skill | " + " | ".join(names) + " |")
        print("|---|" + "---|" * len(names))
        print(f"| data, up to {args.steps} steps on | {_along(ahead, starts, mode, directions)} |")
        for k in range(behaviour.num_skills):
            run = rollout(behaviour, k, env_id, starts, max_steps=args.steps)
            end = run.observations[np.arange(len(starts)), run.lengths]
            print(f"| {k} | {_along(end, starts, mode, directions)} |")


if __name__ == "__main__":
    main()
