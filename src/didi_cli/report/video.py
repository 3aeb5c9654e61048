"""Videos of episodes: states replayed in the env and rendered offscreen, each frame framed
in the colour of the skill in control and labelled with it, written as H.264 mp4
(imageio-ffmpeg, the ``video`` extra) or as an animated GIF (Pillow).

Playback is real time: a frame every ``every`` control steps, shown for ``every`` control
periods (Push acts at 10 Hz; HalfCheetah at 20 Hz, Hopper and Walker2d at 125 Hz, the
MuJoCo envs' frame skip times their timestep). Each episode opens on its first frame held
for half a second, so a viewer sees where one episode ends and the next begins.
"""

from __future__ import annotations

import functools
import importlib
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from didi_cli.errors import UsageError

Frame = npt.NDArray[np.uint8]  # (H, W, 3) RGB
Format = Literal["mp4", "gif"]

VIDEO_EXTRA = 'pip install "didi-cli[video]"'
MAX_FPS = 12.5  # frames per second of play: fast envs skip steps, since rendering is slow
HOLD_SECONDS = 0.5  # each episode's first frame stays this long
BORDER = 4  # pixels of skill colour round the frame
MP4_CRF = 28  # x264's constant-rate factor: flat rendered scenes stay sharp, files small


@dataclass(frozen=True)
class Video:
    """Frames to play at ``fps`` (real time: the env's control rate over the steps a frame
    covers)."""

    frames: list[Frame]
    fps: float


# ---- which format -------------------------------------------------------------------------
@functools.cache
def _ffmpeg_missing() -> str | None:
    """Why imageio-ffmpeg cannot write mp4 here (None: it can)."""
    try:
        ffmpeg = importlib.import_module("imageio_ffmpeg")
        ffmpeg.get_ffmpeg_exe()  # the wheel ships a binary; a bare sdist install may not
    except ImportError:
        return "imageio-ffmpeg is not installed"
    except RuntimeError as e:  # imageio-ffmpeg found no ffmpeg executable
        return f"imageio-ffmpeg has no ffmpeg ({e})"
    return None


@functools.cache
def _say_gif_instead(why: str) -> None:
    # once a process: a comparison of many runs should not repeat it per evaluation
    print(f"didi: videos written as GIF: {why} ({VIDEO_EXTRA} writes mp4)", file=sys.stderr)


def video_format(choice: str) -> Format | None:
    """The format a ``video`` setting writes: ``auto`` is mp4 when imageio-ffmpeg can
    write it, else GIF (said once on stderr); ``none`` is None. An explicit ``mp4`` that
    cannot be written is a usage error, so call this before any work."""
    if choice == "none":
        return None
    if choice == "gif":
        return "gif"
    if choice not in ("mp4", "auto"):
        raise UsageError(f"video = {choice!r} is not a format", hint="use mp4, gif, none or auto")
    missing = _ffmpeg_missing()
    if missing is None:
        return "mp4"
    if choice == "mp4":
        raise UsageError(
            f"video = mp4 needs imageio-ffmpeg: {missing}",
            hint=f"{VIDEO_EXTRA}, or set video=gif",
        )
    _say_gif_instead(missing)
    return "gif"


# ---- frames -------------------------------------------------------------------------------
def skill_colour(skill: int) -> tuple[int, int, int]:
    """The skill's tab10 colour, as in the figures."""
    import matplotlib

    r, g, b, _ = matplotlib.colormaps["tab10"](skill % 10)
    return round(r * 255), round(g * 255), round(b * 255)


def _replayable(env_id: str) -> bool:
    from didi_cli.envs import locomotion_name, push_shape, simulable
    from didi_cli.envs.kitchen import is_kitchen

    known = push_shape(env_id) is not None or locomotion_name(env_id) is not None
    return simulable(env_id) and (known or is_kitchen(env_id))


def _open(env_id: str, size: int) -> Any:
    from didi_cli.envs import make

    return make(env_id, render_mode="rgb_array", size=size)


def _render(
    env: Any, env_id: str, observations: npt.NDArray[np.floating], steps: range
) -> list[Frame]:
    """The frames of ``observations`` (T+1, obs_dim) at ``steps``, by resetting the env to
    each state."""
    from didi_cli.envs import locomotion_name
    from didi_cli.envs.locomotion import render_check, torso_path

    obs = np.asarray(observations, dtype=np.float64)
    # a walker's observation leaves out where its torso is: replay along the integrated path
    xs = None
    if locomotion_name(env_id) is not None:
        xs = torso_path(env_id, obs[None], np.array([len(obs) - 1]))[0, :, 0]
    frames = []
    for t in steps:
        options: dict[str, float | npt.NDArray[np.float64]] = {"state": obs[t]}
        if xs is not None:
            options["x"] = float(xs[t])
        env.reset(options=options)
        frames.append(render_check(env).copy())
    return frames


def replay_frames(
    env_id: str, observations: npt.NDArray[np.floating], *, every: int = 1, size: int = 192
) -> list[Frame] | None:
    """Plain frames of a recorded episode (T+1, obs_dim), every ``every``-th state, by
    setting the env to each state (Push, MuJoCo locomotion, Kitchen); None for other envs."""
    if not _replayable(env_id):
        return None
    env = _open(env_id, size)
    try:
        return _render(env, env_id, observations, range(0, len(observations), every))
    finally:
        env.close()


def _frame_rate(env: Any) -> tuple[int, float]:
    """(control steps per frame, frames per second) for real-time play at most MAX_FPS."""
    rate = float(env.metadata.get("render_fps") or MAX_FPS)  # Gymnasium's control rate
    every = max(1, math.ceil(rate / MAX_FPS - 1e-9))
    return every, rate / every


@functools.cache
def _font() -> Any:
    from PIL import ImageFont

    return ImageFont.load_default(size=11)  # Pillow's own font: nothing to install


def _framed(frame: Frame, colour: tuple[int, int, int], label: str) -> Frame:
    """``frame`` with a border in ``colour`` and ``label`` on a dark tag at its top left."""
    from PIL import Image, ImageDraw

    out = frame.copy()
    out[:BORDER], out[-BORDER:], out[:, :BORDER], out[:, -BORDER:] = (colour,) * 4
    image = Image.fromarray(out)
    draw = ImageDraw.Draw(image)
    font = _font()
    *_, right, bottom = draw.textbbox((BORDER + 3, BORDER + 2), label, font=font)
    draw.rectangle((BORDER, BORDER, right + 3, bottom + 2), fill=(20, 20, 20))
    draw.rectangle((BORDER, BORDER, BORDER + 2, bottom + 2), fill=colour)  # a colour key
    draw.text((BORDER + 5, BORDER + 2), label, font=font, fill=(255, 255, 255))
    return np.asarray(image, dtype=np.uint8)


def replay(
    env_id: str,
    episodes: Sequence[npt.NDArray[np.floating]],
    skills: Sequence[int | Sequence[int]],
    *,
    numbers: Sequence[int] | None = None,
    size: int = 192,
) -> Video | None:
    """A video of recorded episodes, one after another, in real time; None for envs that
    cannot be replayed.

    episodes: each (T+1, obs_dim), the states of one episode. skills: per episode the
    skill in control, one for the whole episode or one per step (a stitched episode).
    numbers: the episodes' numbers in the labels (default 0, 1, ...).
    """
    if not _replayable(env_id) or not episodes:
        return None
    numbers = list(numbers) if numbers is not None else list(range(len(episodes)))
    env = _open(env_id, size)
    try:
        every, fps = _frame_rate(env)
        frames: list[Frame] = []
        for observations, skill, number in zip(episodes, skills, numbers, strict=True):
            steps = range(0, len(observations), every)
            raws = _render(env, env_id, observations, steps)
            for j, (t, raw) in enumerate(zip(steps, raws, strict=True)):
                k = skill if isinstance(skill, int) else skill[min(t, len(skill) - 1)]
                frame = _framed(raw, skill_colour(k), f"skill {k}  episode {number}")
                frames.extend([frame] * (1 + (round(HOLD_SECONDS * fps) if j == 0 else 0)))
    finally:
        env.close()
    return Video(frames, fps)


# ---- files --------------------------------------------------------------------------------
def _even(frame: Frame) -> Frame:
    """``frame`` grown to even sides by repeating its last row and column: yuv420p halves
    the chroma in both directions, so H.264 needs even sizes."""
    h, w = frame.shape[:2]
    if h % 2 == 0 and w % 2 == 0:
        return frame
    return np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")


def write_mp4(path: Path, frames: Sequence[Frame], fps: float) -> Path:
    """Writes ``frames`` (each (H, W, 3) uint8, one size) as H.264 mp4 in yuv420p, which
    every browser and player opens, at ``fps``; odd sizes are padded to even."""
    missing = _ffmpeg_missing()
    if missing is not None:
        raise UsageError(f"writing mp4 needs imageio-ffmpeg: {missing}", hint=VIDEO_EXTRA)
    if not frames:
        raise ValueError("a video needs at least one frame")
    import imageio_ffmpeg

    first = _even(np.asarray(frames[0], dtype=np.uint8))
    height, width = first.shape[:2]
    writer = imageio_ffmpeg.write_frames(
        str(path),
        (width, height),
        fps=fps,
        codec="libx264",
        pix_fmt_out="yuv420p",
        quality=None,  # the rate factor below instead
        macro_block_size=1,  # sizes are even already: no rescaling
        ffmpeg_log_level="error",
        output_params=["-crf", str(MP4_CRF), "-preset", "slow", "-movflags", "+faststart"],
    )
    writer.send(None)  # the generator starts ffmpeg
    try:
        for frame in frames:
            even = _even(np.asarray(frame, dtype=np.uint8))
            if even.shape != first.shape:
                raise ValueError(f"frames differ in size: {even.shape} after {first.shape}")
            writer.send(np.ascontiguousarray(even))
    finally:
        writer.close()
    return path


def write_gif(path: Path, frames: Sequence[Frame], fps: float) -> Path:
    """Writes ``frames`` as an animated GIF that loops (GIF times frames in 1/100 s)."""
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]
    images[0].save(
        path, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0
    )
    return path


def write_video(stem: Path, video: Video, fmt: Format) -> Path:
    """Writes ``video`` as ``stem``.mp4 or ``stem``.gif; returns the file's path."""
    path = stem.with_suffix(f".{fmt}")
    if fmt == "mp4":
        return write_mp4(path, video.frames, video.fps)
    return write_gif(path, video.frames, video.fps)
