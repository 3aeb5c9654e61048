"""Short clips of episodes: frames rendered offscreen, written as an animated GIF (Pillow)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt


def replay_frames(
    env_id: str,
    observations: npt.NDArray[np.floating],
    *,
    border: Sequence[tuple[int, int, int]] | None = None,
    every: int = 1,
    size: int = 192,
) -> list[npt.NDArray[np.uint8]] | None:
    """Frames of a recorded episode, by setting the env to each state; None where the env
    cannot be set to a state (``reset(options={"state": ...})``). ``border``: a colour
    per step, drawn round the frame (the skill in control)."""
    import gymnasium as gym

    import didi_cli.envs  # noqa: F401  (registers the didi ids)
    from didi_cli.envs import push_shape

    if push_shape(env_id) is None:
        return None
    env = gym.make(env_id, render_mode="rgb_array", render_size=size)
    frames = []
    try:
        for t in range(0, len(observations), every):
            env.reset(options={"state": np.asarray(observations[t], dtype=np.float64)})
            frame = np.asarray(env.render(), dtype=np.uint8).copy()
            if border is not None:
                colour = border[min(t, len(border) - 1)]
                frame[:4], frame[-4:], frame[:, :4], frame[:, -4:] = colour, colour, colour, colour
            frames.append(frame)
    finally:
        env.close()
    return frames


def write_gif(path: Path, frames: list[npt.NDArray[np.uint8]], fps: float) -> Path:
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return path
