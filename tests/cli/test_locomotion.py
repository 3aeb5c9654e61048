"""Locomotion end to end with tiny models: built-in data -> prior -> reward-guided skills,
the single reward-guided policy and the planner -> evaluation with returns, scores, the
state-trajectory figure and a clip per skill."""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from pathlib import Path

import pytest

from conftest import Result
from didi_cli.envs.locomotion import mujoco_available
from didi_cli.store import Store
from helpers import TINY_PRIOR, TINY_SKILLS, sets

pytestmark = pytest.mark.skipif(not mujoco_available(), reason="the mujoco extra is not installed")

Didi = Callable[..., Result]
TINY_DATA = sets(
    "episodes=8",
    "episode_steps=60",
    "search_iterations=2",
    "search_directions=2",
    "search_top=1",
    "search_steps=20",
)


@pytest.fixture
def cheetah_prior(didi: Didi, store: Path) -> str:
    data = didi("fetch-data", "halfcheetah-mix", "--json", *TINY_DATA)
    assert data.code == 0, data.stderr
    info = data.json()
    assert info["metrics"]["modes"] == 4 and "normalized_score_median" in info["metrics"]
    trained = didi(
        "train-prior", "--dataset", "dataset/halfcheetah-mix", "--steps", "4", "--json", *TINY_PRIOR
    )
    assert trained.code == 0, trained.stderr
    return str(trained.json()["artifact"])


def test_reward_guided_skills_evaluate_with_scores_figure_and_clips(
    didi: Didi, store: Path, cheetah_prior: str
) -> None:
    reward = sets("reward_weight=1.0", "reward_fit_steps=5")
    skills = didi(
        "train-skills",
        "--prior",
        cheetah_prior,
        "--skills",
        "2",
        "--steps",
        "3",
        "--json",
        *TINY_SKILLS,
        *reward,
    )
    assert skills.code == 0, skills.stderr
    ev = didi(
        "evaluate",
        "skills/halfcheetah-mix",
        "--samples",
        "4",
        "--episodes",
        "2",
        "--json",
        *sets("max_steps=12", "clip_steps=8"),
    )
    assert ev.code == 0, ev.stderr
    out = ev.json()
    for p in out["per_skill"]:
        assert {"return", "return_se", "normalized_score", "normalized_score_se"} <= set(p)
        assert p["episode_length"] == 12.0
        assert 0.0 <= p["upside_down"] <= 1.0 and 0.0 <= p["fell"] <= 1.0
    assert "rollout_diversity" in out["metrics"] and "success_rate" not in out["metrics"]
    assert "torso" in out["notes"]["rollout_feature_space"]
    folder = Path(out["figure"]).parent
    assert (folder / "skills.png").stat().st_size > 0
    suffix = "mp4" if importlib.util.find_spec("imageio_ffmpeg") is not None else "gif"
    clips = [f"skill-0.{suffix}", f"skill-1.{suffix}"]
    assert sorted(p.name for p in folder.glob("skill-*")) == clips
    assert sorted(Path(v).name for v in out["videos"]) == clips

    single = didi(
        "train-skills",
        "--prior",
        cheetah_prior,
        "--steps",
        "3",
        "--json",
        *TINY_SKILLS,
        *reward,
        *sets("method=single"),
    )
    assert single.code == 0, single.stderr
    single_art = Store(store).resolve(single.json()["artifact"])
    assert single_art.manifest.config["skills"] == 1 and "reward.pt" in single_art.manifest.files

    planner_sets = sets(
        "method=diffuser",
        "guide=skills/halfcheetah-mix",
        "planner.plans=2",
        "planner.steps=2",
        "planner.reward_weight=1.0",
    )
    planner = didi("train-skills", "--prior", cheetah_prior, "--json", *planner_sets)
    assert planner.code == 0, planner.stderr
    planner_art = Store(store).resolve(planner.json()["artifact"])
    assert "reward.pt" in planner_art.manifest.files
    # a walker replans every step (whole plans run open loop stop it), and so does its planner
    assert Store(store).resolve("skills/halfcheetah-mix").manifest.config["execute"] == 1
    assert planner_art.manifest.config["execute"] == 1
    ev = didi(
        "evaluate",
        planner.json()["artifact"],
        "--samples",
        "2",
        "--json",
        *sets("planner_episodes=1", "max_steps=3", "clip_steps=0"),
    )
    assert ev.code == 0, ev.stderr
    assert "normalized_score" in ev.json()["per_skill"][0]


def test_planner_reward_guidance_needs_a_rewarded_guide(
    didi: Didi, store: Path, cheetah_prior: str
) -> None:
    plain = didi("train-skills", "--prior", cheetah_prior, "--steps", "2", *TINY_SKILLS)
    assert plain.code == 0, plain.stderr
    planner = didi(
        "train-skills",
        "--prior",
        cheetah_prior,
        *sets("method=diffuser", "guide=skills/halfcheetah-mix", "planner.reward_weight=1.0"),
    )
    assert planner.code == 2 and "has no reward model" in planner.stderr


def test_generated_data_records_the_env_it_was_made_in(didi: Didi, store: Path) -> None:
    data = didi("fetch-data", "halfcheetah-mix", "--json", *TINY_DATA, *sets("env=HalfCheetah-v5"))
    assert data.code == 0, data.stderr
    artifact = Store(store).resolve(data.json()["artifact"])
    assert artifact.manifest.info["env"] == "HalfCheetah-v5"
