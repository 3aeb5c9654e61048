"""Parts of the evaluation that need no trained skills, and the videos an evaluation
publishes (from the tiny skills of tests/fixtures)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from didi_cli.data.episodes import EvalLabels, from_episode_list
from didi_cli.data.view import DatasetView
from didi_cli.eval.evaluate import EvalConfig, _executed_segments, _mode_of_rollouts
from didi_cli.eval.rollout import Rollouts
from didi_cli.report import video
from didi_cli.report.publish import publish_evaluation
from didi_cli.store import Store

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "store-cc6398e"
TINY_EVAL = {"samples": 2, "episodes": 2, "repeats": 2, "max_steps": 12}


def test_executed_segments_are_the_first_steps_as_taken_and_skip_short_episodes() -> None:
    obs = np.arange(3 * 7 * 2, dtype=float).reshape(3, 7, 2)  # 3 episodes, up to 6 steps
    actions = -np.arange(3 * 6, dtype=float).reshape(3, 6, 1)
    lengths = np.array([6, 3, 4])
    r = Rollouts(obs, actions, np.zeros((3, 6)), lengths, np.zeros(3, bool), [{}] * 3)
    short = Rollouts(
        obs[:, :3], actions[:, :2], np.zeros((3, 2)), np.full(3, 2), r.success, [{}] * 3
    )
    segments = _executed_segments([r, short, r], horizon=4)
    assert segments.shape == (4, 4, 3)  # episodes 0 and 2 of r, twice; rows (state, action)
    assert _executed_segments([short], horizon=4).shape[0] == 0
    np.testing.assert_array_equal(segments[1, :, :2], obs[2, :4])
    np.testing.assert_array_equal(segments[1, :, 2], actions[2, :4, 0])


def test_a_rollouts_strategy_is_judged_as_plans_are_over_the_datas_episode_length() -> None:
    # two labelled ways of 40 steps each: right (+x) and left (-x)
    ways = [np.outer(np.arange(40), [sign, 0.0]) for sign in (1.0, -1.0, 1.0, -1.0)]
    episodes = from_episode_list(ways, [np.zeros((40, 1))] * 4, source="test")
    labels = EvalLabels(mode=np.repeat([0, 1, 0, 1], 40), names=("right", "left"))
    view = DatasetView(None, episodes, np.arange(4), np.arange(0))  # type: ignore[arg-type]
    # 120-step episodes: right for 40 steps, then left for 80
    path = np.concatenate([np.arange(41), 40 - np.arange(1, 81)]).astype(float)
    obs = np.zeros((3, 121, 2))
    obs[:, :, 0] = path
    r = Rollouts(obs, np.zeros((3, 120, 1)), np.zeros((3, 120)), np.full(3, 120),
                 np.zeros(3, bool), [{}] * 3)  # fmt: skip
    config = EvalConfig()
    part = _mode_of_rollouts(view, labels, [r], config, within=40)
    assert part.per_skill[0] == {"rollout_mode": "right", "rollout_mode_purity": 1.0}
    assert part.metrics["rollout_mode_coverage"] == 0.5
    # over whole episodes the later windows go left: the same skill reads as mostly left
    whole = _mode_of_rollouts(view, labels, [r], config)
    assert whole.per_skill[0]["rollout_mode"] == "left"
    assert whole.per_skill[0]["rollout_mode_purity"] == 0.6667  # 2 of its 3 windows


def _evaluated(tmp_path: Path, **settings: object) -> tuple[Path, list[int], dict[str, str]]:
    """Evaluates the fixture's 2 Push-T skills: the artifact's folder, the first skill's
    episode lengths, the notes."""
    store = Store(tmp_path / "store")
    shutil.copytree(FIXTURE, store.root)
    config = EvalConfig.model_validate({**TINY_EVAL, **settings})
    evaluation, result = publish_evaluation(store, store.resolve("skills/push-t-mix"), config)
    assert json.loads((evaluation.path / "report.json").read_text())["notes"] == result.notes
    return evaluation.path, [int(n) for n in result.rollouts[0].lengths], result.notes


def test_evaluate_publishes_an_mp4_of_each_skills_episodes(tmp_path: Path) -> None:
    if video._ffmpeg_missing() is not None:
        pytest.skip("imageio-ffmpeg is not installed")
    imageio = pytest.importorskip("imageio.v2")
    folder, lengths, notes = _evaluated(tmp_path)  # video = auto: mp4 where it can
    assert sorted(p.name for p in folder.glob("skill-*")) == ["skill-0.mp4", "skill-1.mp4"]
    assert "skill-0.mp4, skill-1.mp4" in notes["videos"]
    reader = imageio.get_reader(folder / "skill-0.mp4")
    frames, fps = [np.asarray(f) for f in reader], reader.get_meta_data()["fps"]
    reader.close()
    hold = round(video.HOLD_SECONDS * 10)
    assert fps == pytest.approx(10.0)  # Push's control rate: real time
    assert len(frames) == sum(n + 1 + hold for n in lengths)  # both episodes, starts held
    assert frames[0].shape == (192, 192, 3)


def test_evaluate_videos_follow_the_video_setting_and_clip_steps(tmp_path: Path) -> None:
    folder, _, notes = _evaluated(tmp_path / "gif", video="gif", clip_steps=5)
    assert sorted(p.name for p in folder.glob("skill-*")) == ["skill-0.gif", "skill-1.gif"]
    with Image.open(folder / "skill-1.gif") as gif:  # the first episode, cut at 5 steps
        assert gif.n_frames == 5 + 1  # Pillow merges the held frames into one, shown longer
        assert gif.info["duration"] == 100 * (1 + round(video.HOLD_SECONDS * 10))
    assert "up to 5 steps" in notes["videos"]
    folder, _, notes = _evaluated(tmp_path / "none", video="none")
    assert list(folder.glob("skill-*")) == [] and "videos" not in notes
