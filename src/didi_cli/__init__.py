"""didi: diverse, controllable skills from label-free offline behaviour data.

Every stage is a function here (``fetch_data``, ``train_prior``, ``train_skills``,
``evaluate``, ``stitch``, ``interpolate``, ``finetune``), and ``load_skills`` opens a
trained library to act with; see ``didi_cli.api``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from didi_cli.version import __version__

__all__ = [
    "Controller",
    "Skills",
    "__version__",
    "evaluate",
    "fetch_data",
    "finetune",
    "interpolate",
    "load_skills",
    "stitch",
    "train_prior",
    "train_skills",
]

_API = frozenset(__all__) - {"__version__"}  # what loads lazily from didi_cli.api

if TYPE_CHECKING:
    from didi_cli.api import (
        Controller,
        Skills,
        evaluate,
        fetch_data,
        finetune,
        interpolate,
        load_skills,
        stitch,
        train_prior,
        train_skills,
    )


def __getattr__(name: str) -> Any:
    # torch loads only when the API is used, so the CLI and envs start fast
    if name in _API:
        from didi_cli import api

        return getattr(api, name)
    raise AttributeError(name)
