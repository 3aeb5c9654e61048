"""Which feature of a window shows a labelled mixture's strategies (results/tuning.md).

k-means (K = the number of strategies) on the data's own windows from the episodes' first
states, in several features; purity: the share of windows whose cluster's most common
strategy is their own. Labels (infos/mode) are read here only, as in evaluation.

    python scripts/strategy_features.py --store runs/diversity --dataset dataset/push-t-mix
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from didi_cli.data.episodes import read_episodes, read_eval_labels
from didi_cli.data.windows import make_segments
from didi_cli.store import Store
from didi_cli.train.baselines import kmeans


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--store", type=Path, default=Path("artifacts"))
    parser.add_argument("--dataset", default="dataset/push-t-mix")
    parser.add_argument("--horizon", type=int, default=32)
    args = parser.parse_args()
    path = Store(args.store).resolve(args.dataset).file("data.h5")
    episodes, labels = read_episodes(path), read_eval_labels(path)
    if labels is None:
        raise SystemExit(f"{args.dataset} has no infos/mode labels")
    seg = make_segments(episodes, args.horizon)
    first = np.flatnonzero(np.isin(seg.starts, episodes.episode_starts))
    w = seg.gather(first)[..., : episodes.obs_dim] / episodes.observations.std(axis=0)
    truth = labels.mode[seg.starts[first]]
    k = int(truth.max()) + 1
    features = {
        "displacement from the first state, every 4th step": (w[:, 4::4] - w[:, :1]),
        "displacement of the last state": w[:, -1] - w[:, 0],
        "the states as they are, every 4th step": w[:, 4::4],
        "the last state as it is": w[:, -1],
        "the first two dimensions of the last state (Push: the agent)": w[:, -1, :2],
    }
    print("| feature of the window | purity |\n|---|---|")
    for name, f in features.items():
        flat = f.reshape(len(f), -1)
        purity = []
        for seed in range(3):
            c = kmeans(flat, k, seed)[0]
            purity.append(sum(np.bincount(truth[c == j]).max() for j in np.unique(c)) / len(c))
        print(f"| {name} | {np.mean(purity):.3f} |")


if __name__ == "__main__":
    main()
