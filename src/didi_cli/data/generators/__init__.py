"""Scripted data generators: name -> (config model, generate function).

Each generate function takes (config, progress=None) and returns (Episodes, EvalLabels),
or (Episodes, EvalLabels, summary): a line on how the generation went, which fetch-data
prints and records in the dataset's manifest.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pydantic import BaseModel

from didi_cli.data.generators.kitchen_mix import KitchenMixConfig, generate_kitchen_mix
from didi_cli.data.generators.locomotion_mix import (
    LocomotionMixConfig,
    generate_locomotion_mix,
)
from didi_cli.data.generators.point_mix import PointMixConfig, generate_point_mix
from didi_cli.data.generators.push_mix import PushMixConfig, generate_push_mix

__all__ = [
    "GENERATORS",
    "KitchenMixConfig",
    "LocomotionMixConfig",
    "PointMixConfig",
    "PushMixConfig",
    "generate_kitchen_mix",
    "generate_locomotion_mix",
    "generate_point_mix",
    "generate_push_mix",
]

GENERATORS: dict[str, tuple[type[BaseModel], Callable[..., tuple[Any, ...]]]] = {
    "push-mix": (PushMixConfig, generate_push_mix),
    "locomotion-mix": (LocomotionMixConfig, generate_locomotion_mix),
    "point-mix": (PointMixConfig, generate_point_mix),
    "kitchen-mix": (KitchenMixConfig, generate_kitchen_mix),
}
