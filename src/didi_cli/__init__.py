"""didi: diverse, controllable skills from label-free offline behaviour data."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from didi_cli.version import __version__

__all__ = ["Controller", "Skills", "__version__", "load_skills"]

if TYPE_CHECKING:
    from didi_cli.api import Controller, Skills, load_skills


def __getattr__(name: str) -> Any:
    # torch loads only when the API is used, so the CLI and envs start fast
    if name in ("load_skills", "Skills", "Controller"):
        from didi_cli import api

        return getattr(api, name)
    raise AttributeError(name)
