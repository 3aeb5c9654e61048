"""What every importer hands back, and the row flattening they share."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from didi_cli.data.episodes import Episodes


@dataclass
class Imported:
    """Episodes read from a source, with what the source said about them.

    ``env`` is the simulator the source itself names (Minari's env_spec); the caller
    decides whether didi can build it. ``notes`` are what the import changed or assumed.
    """

    episodes: Episodes
    has_rewards: bool
    notes: dict[str, Any] = field(default_factory=dict)
    env: str | None = None
    format: str = ""


def flat_rows(array: np.ndarray, name: str, notes: dict[str, Any]) -> np.ndarray:
    """(N, D) float32 rows; an array of more dimensions per step is flattened, and the
    import says so (the layout of each row is then the user's to know)."""
    array = np.asarray(array, dtype=np.float32)
    if array.ndim == 1:
        return array.reshape(-1, 1)
    if array.ndim > 2:
        flat = array.reshape(array.shape[0], -1)
        notes[f"{name}_flattened"] = (
            f"stored as {tuple(array.shape[1:])} per step; flattened to {flat.shape[1]} columns"
        )
        return flat
    return array
