"""Videos: mp4 through imageio-ffmpeg (read back with imageio), GIF without it, and the
frames a viewer needs (the skill's colour and label, real-time rate, episodes' starts)."""

from __future__ import annotations

import shutil
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from conftest import Result
from didi_cli.envs import make
from didi_cli.errors import UsageError
from didi_cli.eval.evaluate import EvalConfig
from didi_cli.eval.stitch import StitchConfig
from didi_cli.report import publish, video
from didi_cli.report.video import (
    HOLD_SECONDS,
    replay,
    skill_colour,
    video_format,
    write_mp4,
    write_video,
)
from didi_cli.store import Store

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "store-cc6398e"
needs_ffmpeg = pytest.mark.skipif(
    video._ffmpeg_missing() is not None, reason="imageio-ffmpeg is not installed"
)


def _read(path: Path) -> tuple[list[np.ndarray], float]:
    """The frames and frame rate of a video file, as imageio reads them."""
    imageio = pytest.importorskip("imageio.v2")
    reader = imageio.get_reader(path)
    try:
        return [np.asarray(f) for f in reader], float(reader.get_meta_data()["fps"])
    finally:
        reader.close()


def _episode(env_id: str, steps: int) -> np.ndarray:
    """(steps + 1, obs_dim): the states of random actions from the seeded reset."""
    env = make(env_id)
    env.action_space.seed(0)
    obs, _ = env.reset(seed=0)
    states = [obs]
    for _ in range(steps):
        obs, *_ = env.step(env.action_space.sample())
        states.append(obs)
    env.close()
    return np.asarray(states)


@pytest.fixture
def no_ffmpeg(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """imageio-ffmpeg as if it were not installed (an import of it fails)."""
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)
    video._ffmpeg_missing.cache_clear()
    video._say_gif_instead.cache_clear()
    yield
    video._ffmpeg_missing.cache_clear()
    video._say_gif_instead.cache_clear()


@needs_ffmpeg
def test_an_mp4_reads_back_with_its_frames_rate_and_even_size(tmp_path: Path) -> None:
    colours = [(200, 30, 30), (30, 200, 30), (30, 30, 200)] * 3
    frames = [np.full((31, 45, 3), c, np.uint8) for c in colours]  # odd sides
    path = write_mp4(tmp_path / "clip.mp4", frames, fps=10.0)
    back, fps = _read(path)
    assert len(back) == 9 and fps == pytest.approx(10.0)
    assert back[0].shape == (32, 46, 3)  # padded to even, not rescaled
    for got, colour in zip(back, colours, strict=True):
        assert np.abs(got[:31, :45].mean(axis=(0, 1)) - colour).max() < 8
    assert path.stat().st_size < 20_000


@needs_ffmpeg
def test_a_push_replay_is_real_time_framed_in_its_skill_and_holds_each_start(
    tmp_path: Path,
) -> None:
    first, second = _episode("didi/PushT-v0", 20), _episode("didi/PushT-v0", 8)
    clip = replay("didi/PushT-v0", [first, second], [2, [0] * 4 + [3] * 5], size=64)
    assert clip is not None and clip.fps == 10.0  # Push acts at 10 Hz: a frame per step
    hold = round(HOLD_SECONDS * clip.fps)
    assert len(clip.frames) == len(first) + hold + len(second) + hold
    start = len(first) + hold  # the second episode's first frame
    assert all(f is clip.frames[start] for f in clip.frames[start : start + hold + 1])
    edge = [tuple(f[-1, 32]) for f in clip.frames]  # the bottom border's colour
    assert edge[0] == skill_colour(2) and edge[start] == skill_colour(0)
    assert edge[-1] == skill_colour(3)  # a stitched episode: the skill in control
    path = write_video(tmp_path / "push", clip, "mp4")
    back, fps = _read(path)
    assert path.name == "push.mp4" and fps == pytest.approx(10.0)
    assert len(back) == len(clip.frames) and back[0].shape == (64, 64, 3)
    gif = write_video(tmp_path / "push", clip, "gif")
    assert gif.read_bytes()[:6] == b"GIF89a" and gif.stat().st_size > path.stat().st_size


@needs_ffmpeg
@pytest.mark.parametrize(("env_id", "every"), [("HalfCheetah-v4", 2), ("Hopper-v4", 10)])
def test_a_walker_replays_along_its_torso_path_in_real_time(
    tmp_path: Path, env_id: str, every: int
) -> None:
    pytest.importorskip("mujoco")
    states = _episode(env_id, 2 * every)  # 3 frames: steps 0, every, 2 * every
    clip = replay(env_id, [states], [1], size=48)
    assert clip is not None
    rate = 1 / {"HalfCheetah-v4": 0.05, "Hopper-v4": 0.008}[env_id]  # frame skip x timestep
    assert clip.fps == pytest.approx(rate / every)
    assert len(clip.frames) == 3 + round(HOLD_SECONDS * clip.fps)
    back, fps = _read(write_mp4(tmp_path / "walker.mp4", clip.frames, clip.fps))
    assert len(back) == len(clip.frames) and back[0].shape == (48, 48, 3)
    assert fps == pytest.approx(clip.fps)
    assert not np.array_equal(clip.frames[-1], clip.frames[0])  # the body moved


def test_an_env_that_cannot_replay_gives_no_video() -> None:
    assert replay("CartPole-v1", [np.zeros((3, 4))], [0]) is None


def test_mp4_without_imageio_ffmpeg_is_a_usage_error_naming_the_extra(
    no_ffmpeg: None, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    with pytest.raises(UsageError) as raised:
        video_format("mp4")
    assert 'pip install "didi-cli[video]"' in raised.value.one_line()
    assert "\n" not in raised.value.one_line()
    with pytest.raises(UsageError, match="imageio-ffmpeg"):
        write_mp4(tmp_path / "x.mp4", [np.zeros((4, 4, 3), np.uint8)], fps=10.0)
    assert video_format("gif") == "gif" and video_format("none") is None
    assert capsys.readouterr().err == ""
    assert video_format("auto") == "gif" and video_format("auto") == "gif"
    said = capsys.readouterr().err.splitlines()
    assert len(said) == 1 and 'pip install "didi-cli[video]"' in said[0]  # once


def test_an_explicit_mp4_stops_publish_before_any_work(
    no_ffmpeg: None, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_work(*args: object, **kwargs: object) -> None:
        raise AssertionError("evaluated before the format was checked")

    monkeypatch.setattr(publish, "evaluate", no_work)
    monkeypatch.setattr(publish, "stitch", no_work)
    store = Store(tmp_path / "store")
    shutil.copytree(FIXTURE, store.root)
    skills = store.resolve("skills/push-t-mix")
    with pytest.raises(UsageError, match="didi-cli"):
        publish.publish_evaluation(store, skills, EvalConfig(video="mp4"))
    with pytest.raises(UsageError, match="didi-cli"):
        publish.publish_comparison(store, [skills, skills], EvalConfig(video="mp4"))
    with pytest.raises(UsageError, match="didi-cli"):
        publish.publish_stitch(store, skills, "0:8,1:8", StitchConfig(video="mp4"))
    assert store.versions("evaluation", "push-t-mix") == []


def test_the_cli_says_the_missing_extra_in_one_line(
    no_ffmpeg: None, didi: Callable[..., Result], store: Path
) -> None:
    shutil.copytree(FIXTURE, store)
    result = didi("evaluate", "skills/push-t-mix", "--set", "video=mp4", "--json")
    error = result.json()["error"]
    assert result.code == 2 and isinstance(error, dict)
    assert 'pip install "didi-cli[video]"' in error["message"]
    assert not (store / "evaluation").exists()


@needs_ffmpeg
def test_stitch_writes_an_mp4_coloured_by_the_skill_in_control(tmp_path: Path) -> None:
    store = Store(tmp_path / "store")
    shutil.copytree(FIXTURE, store.root)
    skills = store.resolve("skills/push-t-mix")
    config = StitchConfig(episodes=1, reference_episodes=2)
    stitched, result = publish.publish_stitch(store, skills, "0:8,1:8", config)
    assert "stitch.mp4" in stitched.manifest.files and "stitch.gif" not in stitched.manifest.files
    back, fps = _read(stitched.path / "stitch.mp4")
    length = int(result.rollouts.lengths[0])
    assert fps == pytest.approx(10.0)
    assert len(back) == length + 1 + round(HOLD_SECONDS * fps)
    assert "stitch.mp4" in result.notes["video"]
    edge = [f[-1, 96].astype(int) for f in back]  # the bottom border, through the codec
    assert np.abs(edge[0] - skill_colour(0)).max() < 40
    if length > 8:  # the episode reached the second stretch
        assert np.abs(edge[-1] - skill_colour(1)).max() < 40


def test_a_video_setting_outside_the_formats_is_refused() -> None:
    with pytest.raises(UsageError, match="mp4, gif, none"):
        video_format("webm")
