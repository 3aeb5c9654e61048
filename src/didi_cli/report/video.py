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
    """Frames of a recorded episode, by setting the env to each state (Push, MuJoCo
    locomotion); None for other envs. ``border``: a colour
    per step, drawn round the frame (the skill in control)."""
    from didi_cli.envs import locomotion_name, make, push_shape, simulable
    from didi_cli.envs.locomotion import render_check, torso_path

    walker = locomotion_name(env_id) is not None
    if not simulable(env_id) or (push_shape(env_id) is None and not walker):
        return None
    # a walker's observation leaves out where its torso is: replay along the integrated path
    obs = np.asarray(observations)
    xs = torso_path(env_id, obs[None], np.array([len(obs) - 1]))[0, :, 0] if walker else None
    env = make(env_id, render_mode="rgb_array", size=size)
    frames = []
    try:
        for t in range(0, len(observations), every):
            options: dict[str, float | npt.NDArray[np.float64]] = {
                "state": np.asarray(observations[t], dtype=np.float64)
            }
            if xs is not None:
                options["x"] = float(xs[t])
            env.reset(options=options)
            frame = render_check(env).copy()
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
