"""The evaluation's metrics on synthetic behaviour whose answer is known."""

from __future__ import annotations

import numpy as np
import pytest

from didi_cli.eval import metrics as M

H, K, STARTS = 16, 4, 60


def _skills(kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(K * STARTS, H, 2) paths from random 2-D starts: a motion skill moves by its own
    vector wherever it starts; a place skill walks to its own corner of the square."""
    rng = np.random.default_rng(0)
    starts = rng.uniform(-2, 2, (STARTS, 2))
    angles = np.arange(K) * np.pi / 2
    targets = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    t = np.linspace(0, 1, H)[:, None]
    paths = []
    for k in range(K):
        end = starts + targets[k] if kind == "motion" else np.broadcast_to(targets[k], starts.shape)
        paths.append(starts[:, None] + t[None] * (end - starts)[:, None])
    paths_arr = np.concatenate(paths) + 0.01 * rng.standard_normal((K * STARTS, H, 2))
    return paths_arr, np.repeat(np.arange(K), STARTS), np.tile(np.arange(STARTS), K)


def test_the_skill_classifier_recognises_motions_and_places() -> None:
    std = np.ones(2)
    for kind in ("motion", "place"):
        paths, skill, start = _skills(kind)
        assert M.heldout_accuracy(M.skill_features(paths, std), skill, start) > 0.9, kind
    # displacements alone miss what a place skill's paths from different starts share
    paths, skill, start = _skills("place")
    assert M.heldout_accuracy(M.displacement_features(paths, std), skill, start) < 0.7


def test_the_skill_classifier_is_at_chance_on_skills_that_do_the_same() -> None:
    """Collapsed skills, one behaviour per start told apart only by noise: held out they
    score chance, though the same classifier scored on its own fitting data does not."""
    paths, _, start = _skills("motion")
    rng = np.random.default_rng(3)
    same = np.concatenate([paths[:STARTS]] * K) + 0.05 * rng.standard_normal(paths.shape)
    skill = np.repeat(np.arange(K), STARTS)
    feats = M.skill_features(same, np.ones(2), stride=1)
    assert M.heldout_accuracy(feats, skill, start) < 0.35
    assert (M.SkillClassifier(feats, skill).predict(feats) == skill).mean() > 0.4


def test_the_skill_classifier_reads_a_motion_from_few_starts() -> None:
    """A dozen start states are enough: the classifier reads what a skill does, not which
    training start lies nearest."""
    paths, skill, start = _skills("motion")
    few = start < 12
    feats = M.skill_features(paths[few], np.ones(2))
    assert M.heldout_accuracy(feats, skill[few], start[few]) > 0.9


def test_the_skill_classifier_skips_non_finite_rows_and_needs_two_starts() -> None:
    paths, skill, _ = _skills("motion")
    feats = M.skill_features(paths, np.ones(2))
    feats[0] = np.nan
    classifier = M.SkillClassifier(feats, skill)
    assert (classifier.predict(feats[1:]) == skill[1:]).mean() > 0.9
    assert np.isnan(M.heldout_accuracy(feats[:K], skill[:K], np.zeros(K, np.int64)))


def test_displacement_features_ignore_where_a_motion_starts() -> None:
    paths, _, _ = _skills("motion")
    std = np.array([0.5, 2.0])
    moved = paths + np.array([3.0, -1.0])
    np.testing.assert_allclose(
        M.displacement_features(paths, std), M.displacement_features(moved, std)
    )
    assert not np.allclose(M.skill_features(paths, std), M.skill_features(moved, std))


def test_diversity_is_zero_for_one_behaviour_and_grows_with_spread() -> None:
    rng = np.random.default_rng(1)
    same = np.ones((50, 6))
    assert M.diversity(same, rng) == 0.0
    spread = rng.standard_normal((50, 6))
    assert M.diversity(2 * spread, rng) > 1.5 * M.diversity(spread, rng)
    per_start = np.repeat(spread[None], K, axis=0)  # every skill does the same at a start
    assert M.skill_diversity(per_start, rng) == 0.0


def test_in_distribution_says_which_part_of_a_segment_leaves_the_data() -> None:
    rng = np.random.default_rng(0)
    walks = np.cumsum(rng.normal(size=(400, 8, 3)), axis=1)  # 2 state and 1 action dims
    reference, real = walks[:300], walks[300:]
    std = walks.reshape(-1, 3).std(0)
    same = M.in_distribution(real, real, reference, std, obs_dim=2)
    assert same["in_distribution_ratio"] == pytest.approx(1.0)
    moved = real.copy()
    moved[..., 2] += 5 * std[2]  # the actions far from any the data takes, the states not
    scores = M.in_distribution(moved, real, reference, std, obs_dim=2)
    assert scores["in_distribution_ratio_states"] == pytest.approx(1.0)
    assert scores["in_distribution_ratio_actions"] > 3
    assert scores["in_distribution_ratio"] > 1.5


def test_a_dimension_the_data_never_moves_does_not_drown_the_others() -> None:
    # Push-like spreads are their own units; a Kitchen part that never moves (std 1e-6)
    # counts in a thousandth of the largest spread, and all-constant data in ones
    push = np.array([100.0, 120.0, 90.0, 95.0, 1.8])
    np.testing.assert_array_equal(M.std_scale(push), push)
    np.testing.assert_allclose(M.std_scale([0.9, 1e-6, 0.0]), [0.9, 9e-4, 9e-4])
    np.testing.assert_array_equal(M.std_scale(np.zeros(3)), np.ones(3))
    drift = np.zeros((1, 5, 3))
    drift[0, 4] = [0.9, 1e-3, 0.0]  # one std along the arm, a millimetre on the kettle
    features = M.displacement_features(drift, np.array([0.9, 1e-6, 1e-6]), stride=4)
    np.testing.assert_allclose(features, [[1.0, 1e-3 / 9e-4, 0.0]])
