"""k-means-DI and the single policy: clustering and imitation on the shared core."""

from __future__ import annotations

import numpy as np

from didi_cli.train.baselines import kmeans


def test_kmeans_recovers_separated_clusters_whatever_the_seed() -> None:
    rng = np.random.default_rng(0)
    centres = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 5.0]])
    truth = rng.integers(0, 3, 300)
    x = centres[truth] + rng.normal(0, 0.5, (300, 3))
    for seed in range(3):
        labels, centroids = kmeans(x, 3, seed)
        # a bijection between found and true clusters
        pairs = {(int(a), int(b)) for a, b in zip(labels, truth, strict=True)}
        assert len(pairs) == 3
        np.testing.assert_allclose(np.sort(centroids[:, 0]), np.sort(centres[:, 0]), atol=0.3)


def test_kmeans_keeps_k_clusters_when_points_repeat() -> None:
    x = np.repeat(np.array([[0.0], [1.0]]), 10, axis=0)
    labels, centroids = kmeans(x, 2, 0)
    assert sorted(np.unique(labels).tolist()) == [0, 1]
    np.testing.assert_allclose(np.sort(centroids[:, 0]), [0.0, 1.0])
