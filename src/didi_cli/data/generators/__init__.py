"""Scripted data generators: name -> (config model, generate function).

Each generate function takes (config, progress=None) and returns (Episodes, EvalLabels).
"""

from __future__ import annotations

from collections.abc import Callable

from pydantic import BaseModel

from didi_cli.data.episodes import Episodes, EvalLabels
from didi_cli.data.generators.locomotion_mix import (
    LocomotionMixConfig,
    generate_locomotion_mix,
)
from didi_cli.data.generators.point_mix import PointMixConfig, generate_point_mix
from didi_cli.data.generators.push_mix import PushMixConfig, generate_push_mix

__all__ = [
    "GENERATORS",
    "LocomotionMixConfig",
    "PointMixConfig",
    "PushMixConfig",
    "generate_locomotion_mix",
    "generate_point_mix",
    "generate_push_mix",
]

GENERATORS: dict[str, tuple[type[BaseModel], Callable[..., tuple[Episodes, EvalLabels]]]] = {
    "push-mix": (PushMixConfig, generate_push_mix),
    "locomotion-mix": (LocomotionMixConfig, generate_locomotion_mix),
    "point-mix": (PointMixConfig, generate_point_mix),
}
