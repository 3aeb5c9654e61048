"""The judging parts of stitch and interpolate, on hand-made episodes."""

from __future__ import annotations

import numpy as np
import pytest

from didi_cli.eval.interpolate import spearman
from didi_cli.eval.metrics import SkillClassifier
from didi_cli.eval.rollout import Rollouts
from didi_cli.eval.stitch import StitchConfig, _breakdown, _movement, _Reference


def test_spearman_is_one_for_any_increasing_relation_and_handles_ties() -> None:
    x = np.linspace(0, 1, 6)
    assert spearman(x, x**3) == pytest.approx(1.0)
    assert spearman(x, -np.exp(x)) == pytest.approx(-1.0)
    assert spearman(x, np.ones(6)) == 0.0
    # ties share a rank: [1, 2, 2, 3] ranks as [0, 1.5, 1.5, 3]
    assert spearman([1, 2, 3, 4], [1, 2, 2, 3]) == pytest.approx(
        np.corrcoef([0, 1, 2, 3], [0, 1.5, 1.5, 3])[0, 1]
    )


def _episode(obs: np.ndarray, success: bool = False) -> Rollouts:
    t = len(obs) - 1
    return Rollouts(
        obs[None], np.zeros((1, t, 2)), np.zeros((1, t)), np.array([t]), np.array([success]), [{}]
    )


def _reference(movement: float) -> _Reference:
    classifier = SkillClassifier(np.eye(2), np.arange(2))
    return _Reference(classifier, np.ones(2), 8, 1.0, movement)


def test_an_agent_that_stops_is_a_breakdown_and_one_that_moves_is_not() -> None:
    moving = np.stack([np.arange(60.0), np.zeros(60)], axis=1)
    stopped = moving.copy()
    stopped[30:] = stopped[30]
    ref = _reference(float(_movement(moving, np.ones(2), 20).mean()))
    config = StitchConfig()
    assert _breakdown(_episode(moving), 0, moving, ref, config) is None
    why = _breakdown(_episode(stopped), 0, stopped, ref, config)
    assert why is not None and why.startswith("stuck from step 30")
