"""k-means-DI and the single policy: clustering and imitation on the shared core."""

from __future__ import annotations

import numpy as np
import torch

from didi_cli.data.episodes import Episodes
from didi_cli.data.windows import make_segments
from didi_cli.models.skills import MixturePolicy
from didi_cli.train.baselines import ImitationObjective, kmeans
from didi_cli.train.prior import SegmentBatches

CPU = torch.device("cpu")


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


def _imitation(ema_decay: float) -> ImitationObjective:
    rng = np.random.default_rng(0)
    n, d, a = 40, 2, 1
    episodes = Episodes(
        observations=rng.normal(size=(n, d)).astype(np.float32),
        actions=rng.normal(size=(n, a)).astype(np.float32),
        rewards=np.zeros(n, np.float32),
        terminals=np.arange(n) % 10 == 9,
        timeouts=np.zeros(n, bool),
    )
    torch.manual_seed(0)
    policy = MixturePolicy(d, a, modes=2, horizon=4, hidden=16, history=1)
    batches = SegmentBatches(make_segments(episodes, 4, pad_end=True), policy.normalizer, CPU)
    data = (batches, torch.zeros(len(batches), dtype=torch.long))
    return ImitationObjective(
        policy, data, data, batch_size=8, learning_rate=1e-2, lr_schedule="constant",
        steps=20, ema_decay=ema_decay,
    )  # fmt: skip


def test_an_imitations_moving_average_is_what_it_publishes_and_validates() -> None:
    plain, averaged = _imitation(0.0), _imitation(0.9)
    first = {k: v.clone() for k, v in averaged.policy.state_dict().items()}
    for objective in (plain, averaged):
        torch.manual_seed(1)  # the same batches for both
        for t in range(20):
            objective.step(t)
    trained, published = averaged.modules()["trained"], averaged.modules()["policy"]
    assert trained is averaged.policy and "trained" not in plain.modules()
    # the same steps train the same weights; what is published lies between them and the
    # start, nearer the end (early steps have little weight)
    for key, value in plain.policy.state_dict().items():
        assert torch.equal(trained.state_dict()[key], value)

    def flat(params: dict[str, torch.Tensor]) -> torch.Tensor:
        return torch.cat([v.flatten() for k, v in params.items() if "normalizer" not in k])

    w, e, s = flat(trained.state_dict()), flat(published.state_dict()), flat(first)
    assert not torch.allclose(e, w)
    assert (e - w).norm() < (s - w).norm()
    assert averaged.validate()["val/imitation"] != plain.validate()["val/imitation"]
