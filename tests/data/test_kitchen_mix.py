"""The kitchen-mix generator: seeded, complete episodes, labels of the subtask under way."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

pytest.importorskip("gymnasium_robotics", reason="the kitchen extra is not installed")
pytest.importorskip("mink", reason="kitchen-mix needs mink (the kitchen extra)")

from didi_cli.data.generators import GENERATORS
from didi_cli.data.generators.kitchen_mix import (
    KitchenMixConfig,
    generate_kitchen_mix,
    generate_with_stats,
)
from didi_cli.envs.kitchen import TASKS, completions

# two quick subtasks keep the episodes short
TINY = {"episodes": 2, "seed": 5, "tasks": ("bottom burner", "top burner"), "subtasks": (2, 2)}


@pytest.fixture(scope="module")
def generated() -> tuple:
    return generate_with_stats(KitchenMixConfig(**TINY))


def test_registry_and_config() -> None:
    assert GENERATORS["kitchen-mix"] == (KitchenMixConfig, generate_kitchen_mix)
    with pytest.raises(ValidationError):
        KitchenMixConfig(tasks=("dishes",))
    with pytest.raises(ValidationError):
        KitchenMixConfig(subtasks=(3, 2))
    assert KitchenMixConfig().episodes >= 500


def test_every_episode_completes_its_subtasks_by_the_envs_check(generated: tuple) -> None:
    episodes, labels, stats = generated
    assert episodes.num_episodes == 2 and episodes.obs_dim == 59 and episodes.act_dim == 9
    assert labels.names == TASKS and labels.mode.shape == (episodes.num_transitions,)
    assert np.all(np.abs(episodes.actions) <= 1.0)
    for start, end in zip(episodes.episode_starts, episodes.episode_ends, strict=True):
        drawn = np.unique(labels.mode[start:end])
        assert sorted(TASKS[k] for k in drawn) == ["bottom burner", "top burner"]
        assert completions(episodes.observations[end - 1])[drawn].all()
    # the env's reward counts tasks done at a step: one per subtask here
    assert episodes.rewards.sum() == pytest.approx(4.0)
    assert stats.episodes == 2 and 0.0 <= stats.success_rate <= 1.0


def test_same_seed_same_arrays(generated: tuple) -> None:
    again, labels, _ = generate_with_stats(KitchenMixConfig(**TINY))
    first, first_labels, _ = generated
    for key in ("observations", "actions", "rewards", "timeouts"):
        assert getattr(first, key).tobytes() == getattr(again, key).tobytes(), key
    assert first_labels.mode.tobytes() == labels.mode.tobytes()
