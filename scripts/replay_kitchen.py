"""How closely didi/FrankaKitchen-v1 replays a Kitchen dataset: each episode's recorded
actions stepped from its first recorded state, the largest position error per episode
(radians and metres) against the recorded states.

SOURCE is a dataset in the store (dataset/kitchen-complete-v0) or a file or directory to
import as `didi fetch-data` does (a D4RL kitchen HDF5 file, a Minari kitchen dataset); D4RL's
files get their velocities estimated first (didi_cli/data/kitchen.py).

    python scripts/replay_kitchen.py dataset/kitchen-complete-v0 --store artifacts
    python scripts/replay_kitchen.py ~/data/mini_kitchen_microwave_kettle_light_slider-v0.hdf5
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from didi_cli.data.episodes import Episodes, read_episodes
from didi_cli.data.importers import import_path
from didi_cli.data.kitchen import kitchen_layout, replay_error
from didi_cli.envs.kitchen import KITCHEN_ID
from didi_cli.errors import DidiError
from didi_cli.store import Store, default_root


def _episodes(source: str, store: Path | None) -> Episodes:
    path = Path(source).expanduser()
    if path.exists():
        return kitchen_layout(import_path(path), KITCHEN_ID).episodes
    artifact = Store(store if store is not None else default_root()).resolve(source)
    return read_episodes(artifact.file("data.h5"))


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("source", help="dataset/NAME in the store, or a file to import")
    parser.add_argument("--store", type=Path, default=None, help="the store (default: didi's)")
    parser.add_argument("--episodes", type=int, default=None, help="only the first N episodes")
    args = parser.parse_args()
    try:
        errors = replay_error(KITCHEN_ID, _episodes(args.source, args.store), args.episodes)
    except DidiError as exc:  # a missing dataset, a file of another layout: one line
        raise SystemExit(f"error: {exc.one_line()}") from None
    for i, error in enumerate(errors):
        print(f"episode {i}: {error:.3g}")
    print(
        f"{len(errors)} episodes: median {np.median(errors):.3g}, largest {errors.max():.3g} "
        f"(episode {int(errors.argmax())})"
    )


if __name__ == "__main__":
    main()
