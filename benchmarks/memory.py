"""Peak memory of fetch-data, train-prior and train-skills against the size of the data.

    python benchmarks/memory.py --transitions 1000000 3000000 10000000

For each size: writes a synthetic D4RL-layout file (obs 17, act 6, float32, episodes of
1,000 steps; the rows alone are 92 bytes a transition), then runs each command in a fresh
process under ``/usr/bin/time -v`` in a scratch store (a few training steps: memory, not
speed, is measured; the skills run's bank is small, its size does not grow with the
data) and prints one JSON line per command: peak RSS, the rows' size and their ratio.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import h5py
import numpy as np

OBS, ACT, EPISODE = 17, 6, 1000


def write_data(path: Path, n: int, seed: int = 0) -> None:
    """n transitions in chunks, so that writing the file needs little memory itself."""
    rng = np.random.default_rng(seed)
    with h5py.File(path, "w") as f:
        obs = f.create_dataset("observations", (n, OBS), dtype="float32")
        act = f.create_dataset("actions", (n, ACT), dtype="float32")
        rew = f.create_dataset("rewards", (n,), dtype="float32")
        f.create_dataset("terminals", data=np.zeros(n, dtype=bool))
        timeouts = np.zeros(n, dtype=bool)
        timeouts[EPISODE - 1 :: EPISODE] = True
        timeouts[-1] = True
        f.create_dataset("timeouts", data=timeouts)
        step = 1_000_000
        for a in range(0, n, step):
            b = min(n, a + step)
            walk = np.cumsum(rng.normal(0, 0.1, (b - a, OBS)), axis=0, dtype=np.float32)
            obs[a:b] = walk
            act[a:b] = rng.uniform(-1, 1, (b - a, ACT)).astype(np.float32)
            rew[a:b] = rng.normal(0, 1, b - a).astype(np.float32)


def peak_kb(args: list[str], store: Path) -> int:
    done = subprocess.run(
        ["/usr/bin/time", "-v", sys.executable, "-m", "didi_cli", *args, "--store", str(store),
         "--json"],
        capture_output=True, text=True,
    )  # fmt: skip
    if done.returncode != 0:
        said = [line for line in done.stderr.splitlines() if line.startswith("error:")]
        raise SystemExit(f"didi {' '.join(args)} failed: {said[-1] if said else done.stderr}")
    found = re.search(r"Maximum resident set size \(kbytes\): (\d+)", done.stderr)
    assert found, done.stderr
    return int(found.group(1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--transitions", type=int, nargs="+", default=[1_000_000])
    parser.add_argument("--dir", type=Path, default=None, help="scratch directory")
    args = parser.parse_args()
    small = (
        "--steps",
        "2",
        "--threads",
        "1",
        "--set",
        "val_every=2",
        "--set",
        "checkpoint_every=2",
    )
    skills = ("--set", "bank_states=64", "--set", "idm_steps=10")
    with tempfile.TemporaryDirectory(dir=args.dir) as scratch:
        for n in args.transitions:
            root = Path(scratch) / str(n)
            root.mkdir()
            data = root / "data.hdf5"
            write_data(data, n)
            rows_mb = n * (OBS + ACT) * 4 / 2**20
            commands = {
                "fetch-data": ["fetch-data", "big", "--from", str(data)],
                "train-prior": ["train-prior", "--dataset", "dataset/big", *small],
                "train-skills": ["train-skills", "--prior", "prior/big", *small, *skills],
            }
            for name, command in commands.items():
                peak = peak_kb(command, root / "store") / 1024
                row = {"transitions": n, "command": name, "peak_mb": round(peak, 1),
                       "rows_mb": round(rows_mb, 1), "ratio": round(peak / rows_mb, 2)}  # fmt: skip
                print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
