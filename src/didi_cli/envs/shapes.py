"""Block shapes of the Push environments and the coverage that defines their reward.

Every shape is a union of axis-aligned boxes in body coordinates, with the body origin at
the centre of the top edge (the point Push-T reports as block_x, block_y). A pose is
(x, y, angle); a body-frame point v sits in the world at R(angle) v + (x, y).
Pure numpy and shapely: the dataset importer derives rewards from these functions without
building a physics space.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cache
from typing import overload

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry import Polygon, box
from shapely.ops import unary_union

Box = tuple[float, float, float, float]  # (x_min, y_min, x_max, y_max)
Pose = tuple[float, float, float]  # (x, y, angle)
F64Array = npt.NDArray[np.float64]

SCALE = 30.0
SUCCESS_COVERAGE = 0.95
GOAL_POSE: Pose = (256.0, 256.0, np.pi / 4)


def _scaled(*boxes: Box) -> tuple[Box, ...]:
    return tuple((x0 * SCALE, y0 * SCALE, x1 * SCALE, y1 * SCALE) for x0, y0, x1, y1 in boxes)


# Boxes in units of SCALE; T is Push-T's block, F and 7 reuse the same bars.
SHAPES: dict[str, tuple[Box, ...]] = {
    "T": _scaled((-2.0, 0.0, 2.0, 1.0), (-0.5, 1.0, 0.5, 4.0)),
    "F": _scaled((-1.5, 0.0, 1.5, 1.0), (-1.5, 1.0, -0.5, 4.0), (-0.5, 2.0, 1.0, 3.0)),
    "7": _scaled((-2.0, 0.0, 2.0, 1.0), (1.0, 1.0, 2.0, 4.0)),
}


def check_shape(shape: str) -> str:
    """Returns shape, or raises ValueError listing the valid names."""
    if shape not in SHAPES:
        valid = ", ".join(repr(s) for s in SHAPES)
        raise ValueError(f"unknown block shape {shape!r}; valid shapes: {valid}")
    return shape


def _outline(shape: str) -> F64Array:
    """(K, 2) exterior of the union of the shape's boxes, body frame, not closed."""
    union = unary_union([box(*b) for b in SHAPES[shape]])
    if not isinstance(union, Polygon):  # the boxes of every shape touch along edges
        raise AssertionError(f"shape {shape} is not one polygon")
    return np.asarray(union.exterior.coords, dtype=np.float64)[:-1]


_OUTLINES: dict[str, F64Array] = {name: _outline(name) for name in SHAPES}


def shape_outline(shape: str) -> F64Array:
    """(K, 2) body-frame outline of the shape (a copy), not closed."""
    return _OUTLINES[check_shape(shape)].copy()


def shape_area(shape: str) -> float:
    return float(sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in SHAPES[check_shape(shape)]))


@cache  # read on every step of a downstream task (its success is positional)
def centre_of_mass(shape: str) -> tuple[float, float]:
    """Body-frame centre of mass of a uniform-density block."""
    boxes = SHAPES[check_shape(shape)]
    areas = np.array([(x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in boxes])
    centres = np.array([((x0 + x1) / 2, (y0 + y1) / 2) for x0, y0, x1, y1 in boxes])
    cx, cy = (areas[:, None] * centres).sum(0) / areas.sum()
    return float(cx), float(cy)


def com_world(shape: str, pose: Sequence[float] | npt.ArrayLike) -> F64Array:
    """(2,) workspace position of the block's centre of mass at pose (x, y, angle)."""
    x, y, angle = (float(v) for v in np.asarray(pose, dtype=np.float64).reshape(3))
    cx, cy = centre_of_mass(shape)
    c, s = np.cos(angle), np.sin(angle)
    return np.array([x + c * cx - s * cy, y + s * cx + c * cy])


def outline_world(shape: str, poses: npt.ArrayLike) -> F64Array:
    """World outline vertices: poses (N, 3) -> (N, K, 2); a single pose (3,) -> (K, 2)."""
    p = np.asarray(poses, dtype=np.float64)
    single = p.ndim == 1
    p = p.reshape(-1, 3)
    verts = _OUTLINES[check_shape(shape)]
    cos, sin = np.cos(p[:, 2])[:, None], np.sin(p[:, 2])[:, None]
    x = cos * verts[None, :, 0] - sin * verts[None, :, 1] + p[:, 0:1]
    y = sin * verts[None, :, 0] + cos * verts[None, :, 1] + p[:, 1:2]
    out = np.stack([x, y], axis=-1)
    return out[0] if single else out


def block_polygon(shape: str, pose: Sequence[float] | npt.ArrayLike) -> Polygon:
    """The block's footprint at pose (x, y, angle) as a shapely polygon."""
    return Polygon(outline_world(shape, np.asarray(pose, dtype=np.float64).reshape(3)))


def coverage(
    shape: str,
    block_pose: Sequence[float] | npt.ArrayLike,
    goal_pose: Sequence[float] | npt.ArrayLike = GOAL_POSE,
) -> float:
    """area(goal ∩ block) / area(goal), the goal being the same shape at goal_pose."""
    goal = block_polygon(shape, goal_pose)
    return float(goal.intersection(block_polygon(shape, block_pose)).area / goal.area)


def coverage_with_goal(shape: str, block_pose: npt.ArrayLike, goal: Polygon) -> float:
    """coverage() against a goal polygon built once (the env's per-step path)."""
    return float(goal.intersection(block_polygon(shape, block_pose)).area / goal.area)


def coverage_of_poses(
    shape: str,
    poses: npt.ArrayLike,
    goal_pose: Sequence[float] | npt.ArrayLike = GOAL_POSE,
) -> F64Array:
    """Coverage of many block poses at once: poses (N, 3) -> (N,) float64."""
    p = np.asarray(poses, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"poses must have shape (N, 3), got {p.shape}")
    if p.shape[0] == 0:
        return np.zeros(0, dtype=np.float64)
    goal = block_polygon(shape, goal_pose)
    blocks = shapely.polygons(outline_world(shape, p))
    return np.asarray(shapely.area(shapely.intersection(blocks, goal)) / goal.area, np.float64)


@overload
def reward_from_coverage(cov: float) -> float: ...
@overload
def reward_from_coverage(cov: npt.NDArray[np.floating]) -> F64Array: ...
def reward_from_coverage(cov: float | npt.NDArray[np.floating]) -> float | F64Array:
    """Push-T's reward: clip(coverage / 0.95, 0, 1)."""
    reward = np.clip(np.asarray(cov, dtype=np.float64) / SUCCESS_COVERAGE, 0.0, 1.0)
    return float(reward) if reward.ndim == 0 else reward
