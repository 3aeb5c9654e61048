"""Writes the copy of the 206 human Push-T demonstrations that ships inside didi
(src/didi_cli/data/bundled/pusht-human.hdf5) from the Diffusion Policy zarr store:

    python scripts/bundle_pusht_human.py ../shared/datasets/pusht_cchi_v7_replay.zarr

The file holds what didi's zarr import reads (states, actions, episode ends as
D4RL-layout observations, actions, terminals, timeouts), gzip-compressed, so that
``didi fetch-data pusht-human`` gives the same episodes offline as the import of the
archive does (tests/data/test_bundled.py checks it where the archive is at hand).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import h5py
import numpy as np

from didi_cli.data.importers import import_zarr

OUT = Path(__file__).resolve().parents[1] / "src/didi_cli/data/bundled/pusht-human.hdf5"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("zarr", type=Path, help="pusht_cchi_v7_replay.zarr (or pusht.zip)")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    episodes = import_zarr(args.zarr).episodes
    columns = {
        "observations": episodes.observations.astype(np.float32),
        "actions": episodes.actions.astype(np.float32),
        "terminals": episodes.terminals.astype(bool),
        "timeouts": episodes.timeouts.astype(bool),
    }
    with h5py.File(args.out, "w", track_order=True) as f:
        for key, value in columns.items():
            f.create_dataset(key, data=value, compression="gzip", compression_opts=9, shuffle=True)
        f.attrs["source"] = "pusht_cchi_v7_replay.zarr (Diffusion Policy, Chi et al. 2023)"
        f.attrs["licence"] = "MIT"
    steps, size = len(episodes.observations), args.out.stat().st_size
    print(f"{args.out}: {len(episodes.episode_starts)} episodes, {steps} steps, {size} B")


if __name__ == "__main__":
    main()
