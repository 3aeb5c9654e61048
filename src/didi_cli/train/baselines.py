"""Baselines that share DIDI's policy, loop and artifacts: k-means-DI and the single policy.

``kmeans-di``: k-means with K clusters over the training segments' state displacements
(the feature DIDI's discriminator reads); skill z = cluster id, and the policy imitates
its cluster: pi(s_t, z) regressed onto the cluster's segments. ``single``: the same with
one cluster, behaviour cloning of whole segments. Either publishes a skills artifact
that ``evaluate``, ``load_skills`` and the later commands treat like DIDI's.
"""

from __future__ import annotations

import copy

import numpy as np
import numpy.typing as npt
import torch
import torch.nn.functional as F

from didi_cli.config import Precision
from didi_cli.models.skills import MixturePolicy, SkillPolicy, displacement_features
from didi_cli.train.loop import Metrics, autocast, compile_forward, set_learning_rate
from didi_cli.train.prior import SegmentBatches, ema_update


def kmeans(
    x: npt.NDArray[np.floating], k: int, seed: int, *, iters: int = 50, restarts: int = 4
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """Lloyd's k-means with k-means++ seeding; the best of ``restarts`` by inertia.

    Returns (labels (N,), centroids (k, F)).
    """
    data: npt.NDArray[np.float64] = np.asarray(x, dtype=np.float64)
    rng = np.random.default_rng(seed)
    best: tuple[float, npt.NDArray[np.int64], npt.NDArray[np.float64]] | None = None
    centroids: npt.NDArray[np.float64]
    sq = (data**2).sum(1)
    for _ in range(restarts):
        centroids = data[[int(rng.integers(len(data)))]]
        while len(centroids) < k:  # k-means++: far points are likelier seeds
            d2 = np.maximum(_sq_dist(data, sq, centroids).min(1), 0.0)
            p = d2 / d2.sum() if d2.sum() > 0 else None
            centroids = np.vstack([centroids, data[rng.choice(len(data), p=p)]])
        for _ in range(iters):
            labels = _sq_dist(data, sq, centroids).argmin(1)
            moved = np.stack(
                [
                    data[labels == j].mean(0) if (labels == j).any() else centroids[j]
                    for j in range(k)
                ]
            )
            if np.allclose(moved, centroids):
                break
            centroids = moved.astype(np.float64)
        d2 = _sq_dist(data, sq, centroids)
        labels = d2.argmin(1)
        inertia = float(np.maximum(d2[np.arange(len(data)), labels], 0).sum())
        if best is None or inertia < best[0]:
            best = (inertia, labels.astype(np.int64), centroids)
    assert best is not None
    return best[1], best[2]


def _sq_dist(
    x: npt.NDArray[np.float64], sq: npt.NDArray[np.float64], c: npt.NDArray[np.floating]
) -> npt.NDArray[np.float64]:
    return np.asarray(sq[:, None] - 2 * x @ c.T + (c**2).sum(1)[None, :])


def segment_clusters(
    batches: SegmentBatches, obs_dim: int, k: int, seed: int
) -> tuple[torch.Tensor, npt.NDArray[np.float64]]:
    """(cluster id of every segment in batches, centroids) in displacement features."""
    feats = _features(batches, obs_dim)
    if k == 1:
        return torch.zeros(len(batches), dtype=torch.long), feats.mean(0, keepdims=True)
    labels, centroids = kmeans(feats, k, seed)
    return torch.as_tensor(labels), centroids


def assign(
    batches: SegmentBatches, obs_dim: int, centroids: npt.NDArray[np.float64]
) -> torch.Tensor:
    """Nearest centroid of every segment in batches."""
    feats = _features(batches, obs_dim)
    return torch.as_tensor(_sq_dist(feats, (feats**2).sum(1), centroids).argmin(1))


def _features(batches: SegmentBatches, obs_dim: int) -> npt.NDArray[np.float64]:
    out = []
    for part in torch.arange(len(batches), device=batches.device).split(4096):
        out.append(displacement_features(batches.take(part), obs_dim))
    return torch.cat(out).double().cpu().numpy()


class ImitationObjective:
    """pi(s_t, z) regressed onto the dataset segments labelled z (all but row 0's state,
    which is given). A ``MixturePolicy`` (``single`` with modes > 1) is fitted by its
    mixture's likelihood instead. With ``ema_decay`` > 0 a moving average of the weights
    is what validates and is published (its decay ramps up from 0, so early steps count)."""

    def __init__(
        self,
        policy: SkillPolicy | MixturePolicy,
        train: tuple[SegmentBatches, torch.Tensor],
        val: tuple[SegmentBatches, torch.Tensor] | None,
        *,
        batch_size: int,
        learning_rate: float,
        lr_schedule: str,
        steps: int,
        precision: Precision = "auto",
        compile: bool = False,
        ema_decay: float = 0.0,
    ) -> None:
        self.policy, self.train, self.val, self.batch_size = policy, train, val, batch_size
        self.ema_decay = ema_decay
        self.ema = copy.deepcopy(policy).requires_grad_(False) if ema_decay > 0 else None
        self.optimizer = torch.optim.Adam(policy.parameters(), lr=learning_rate)
        self.learning_rate, self.lr_schedule, self.steps = learning_rate, lr_schedule, steps
        self.precision = precision
        if compile:
            compile_forward(policy.net)

    def modules(self) -> dict[str, torch.nn.Module]:
        if self.ema is None:
            return {"policy": self.policy}
        return {"policy": self.ema, "trained": self.policy}  # "policy" is what is published

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"policy": self.optimizer}

    def _loss(
        self,
        policy: SkillPolicy | MixturePolicy,
        batches: SegmentBatches,
        labels: torch.Tensor,
        idx: torch.Tensor,
    ) -> torch.Tensor:
        segment = batches.take(idx)
        d, h = policy.obs_dim, policy.history
        state = segment[:, 0, :d]
        past = batches.past(idx, h - 1)[..., :d] if h > 1 else None
        if isinstance(policy, MixturePolicy):
            return policy.nll(state, past, segment)
        z = F.one_hot(labels[idx].to(segment.device), policy.num_skills).float()
        return F.mse_loss(policy(state, z, past), segment)

    def step(self, t: int) -> Metrics:
        batches, labels = self.train
        idx = torch.randint(0, len(batches), (self.batch_size,), device=batches.device)
        with autocast(batches.device, self.precision):
            loss = self._loss(self.policy, batches, labels, idx)
        set_learning_rate(self.optimizer, self.learning_rate, self.lr_schedule, t, self.steps)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        if self.ema is not None:
            ema_update(self.ema, self.policy, min(self.ema_decay, (1 + t) / (10 + t)))
        return {"loss/imitation": loss.detach()}

    def validate(self) -> dict[str, float]:
        if self.val is None:
            return {}
        batches, labels = self.val
        n = min(len(batches), 1024)
        idx = torch.linspace(0, len(batches) - 1, n).long().to(batches.device)
        with torch.no_grad():
            policy = self.ema if self.ema is not None else self.policy
            return {"val/imitation": float(self._loss(policy, batches, labels, idx))}
