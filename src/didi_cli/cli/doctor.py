"""``didi doctor``: what a bug report needs (versions, device, store)."""

from __future__ import annotations

import importlib.metadata
import os
import platform
import sys
from pathlib import Path

from rich.table import Table

from didi_cli.cli.common import JsonOpt, StoreOpt, emit_json, stdout
from didi_cli.store import Store, default_root
from didi_cli.version import __version__

_PACKAGES = (
    "torch",
    "numpy",
    "h5py",
    "pydantic",
    "typer",
    "rich",
    "gymnasium",
    "pymunk",
    "shapely",
    "zarr",
    "numcodecs",
    "mujoco",
    "gymnasium-robotics",
    "mink",
)


def _size(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def doctor(store: StoreOpt = None, json_: JsonOpt = False) -> None:
    """Print versions, the compute device and the store path."""
    versions = {}
    for package in _PACKAGES:
        try:
            versions[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            versions[package] = "not installed"
    import torch

    from didi_cli.runtime import thread_choice

    threads, why = thread_choice(None)  # what a command run now would choose
    root = (store if store is not None else default_root()).resolve()
    report = {
        "didi": __version__,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "packages": versions,
        "cuda_available": torch.cuda.is_available(),
        "cuda_device": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
        "threads": threads,
        "threads_why": why,
        "store": str(root),
        "store_artifacts": len(Store(root).list()),
        # what didi keeps beside the artifacts; each may be deleted to reclaim the space
        "store_kept_mb": {
            part: round(_size(root / part) / 2**20, 1)
            for part in (".banks", ".downloads", ".logs", ".runs")
            if (root / part).is_dir()
        },
        "MUJOCO_GL": os.environ.get("MUJOCO_GL"),
    }
    if json_:
        emit_json({"artifact": None, **report})
        return
    table = Table("what", "value", show_header=False)
    for key, value in report.items():
        if key == "packages":
            for package, version in versions.items():
                table.add_row(package, version)
        else:
            table.add_row(key, str(value))
    stdout.print(table)
