"""Module weights to and from disk: state dicts only, loaded with ``weights_only=True``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import nn

from didi_cli.errors import StoreError, first_line


def save_torch(obj: Any, path: Path) -> None:
    """torch.save through a Python file object, so that a failed write (a full disk)
    raises an OSError that says so, where torch's own writer reports a bare position."""
    with path.open("wb") as handle:
        torch.save(obj, handle)


def load_into(module: nn.Module, path: Path) -> nn.Module:
    """Loads the state dict at ``path`` into ``module``; one that does not fit it (other
    keys or shapes) is a damaged artifact."""
    try:
        module.load_state_dict(load_weights(path))
    except RuntimeError as exc:
        raise StoreError(
            f"{path} is damaged: its weights do not fit the model its manifest describes "
            f"({first_line(exc)[:200]})",
            hint="fetch or train the artifact again",
        ) from None
    return module


def load_weights(path: Path) -> dict[str, torch.Tensor]:
    """A state dict saved by didi; a damaged or foreign file is a damaged artifact."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise StoreError(f"{path} is missing", hint="fetch or train the artifact again") from None
    except Exception as exc:  # torch raises many types (and pickle's) for a bad file
        raise StoreError(
            f"{path} is damaged: not a weights file didi wrote ({type(exc).__name__})",
            hint="fetch or train the artifact again",
        ) from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise StoreError(
            f"{path} is damaged: it holds no state dict of tensors",
            hint="fetch or train the artifact again",
        )
    return state
