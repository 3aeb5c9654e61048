"""Top-down RGB frames of a Push scene, drawn with PIL (no display needed).

Image x grows to the right and y downwards, the same as workspace coordinates.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from PIL import Image, ImageDraw

from didi_cli.envs.shapes import Box, outline_world

WORKSPACE_SIZE = 512.0
WALL_LOW, WALL_HIGH = 5.0, 506.0

_BACKGROUND = (255, 255, 255)
_OUTSIDE = (200, 200, 200)
_GOAL_FILL = (168, 228, 160)
_GOAL_EDGE = (40, 140, 40)
_BLOCK_FILL = (119, 136, 153)
_BLOCK_EDGE = (60, 70, 80)
_AGENT = (65, 105, 225)
_OBSTACLE = (150, 75, 40)


def render_frame(
    shape: str,
    *,
    block_pose: Sequence[float] | npt.ArrayLike,
    goal_pose: Sequence[float] | npt.ArrayLike,
    agent_pos: Sequence[float] | npt.ArrayLike,
    agent_radius: float,
    obstacles: Sequence[Box] = (),
    size: int = 256,
) -> npt.NDArray[np.uint8]:
    """(size, size, 3) uint8 frame: walls, goal, obstacles, block, then agent on top."""
    k = size / WORKSPACE_SIZE
    image = Image.new("RGB", (size, size), _OUTSIDE)
    draw = ImageDraw.Draw(image)
    draw.rectangle((WALL_LOW * k, WALL_LOW * k, WALL_HIGH * k, WALL_HIGH * k), fill=_BACKGROUND)

    def polygon(vertices: npt.NDArray[np.float64]) -> list[tuple[float, float]]:
        return [(float(x) * k, float(y) * k) for x, y in vertices]

    draw.polygon(polygon(outline_world(shape, goal_pose)), fill=_GOAL_FILL, outline=_GOAL_EDGE)
    for x0, y0, x1, y1 in obstacles:
        draw.rectangle((x0 * k, y0 * k, x1 * k, y1 * k), fill=_OBSTACLE)
    draw.polygon(polygon(outline_world(shape, block_pose)), fill=_BLOCK_FILL, outline=_BLOCK_EDGE)
    ax, ay = (float(v) * k for v in np.asarray(agent_pos, dtype=np.float64).reshape(2))
    r = agent_radius * k
    draw.ellipse((ax - r, ay - r, ax + r, ay + r), fill=_AGENT)
    return np.asarray(image, dtype=np.uint8)
