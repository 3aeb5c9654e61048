"""Metrics on generated behaviour, pure numpy.

Feature space (stated in every report): ``displacement``: for each segment, the state at
every ``stride``-th step minus the segment's first state, in units of the dataset's
per-dimension standard deviation, flattened. Diversity and multimodality follow the
Action2Motion definition (docs/method.md, "Evaluation").
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

F = npt.NDArray[np.float64]
FEATURE_SPACE = (
    "state displacement from the segment start, every {stride}th step, in dataset std units"
)


# a dimension is measured in its own standard deviations only down to this share of the
# largest one's: a part the data never moves (Kitchen's kettle and hinge doors: std 1e-6)
# would otherwise turn a plan's 1e-3 drift into thousands of units and drown every other
# dimension; Push's and the walkers' dimensions all lie above it
SCALE_FLOOR = 1e-3


def std_scale(std: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """The per-dimension units of the feature spaces: the data's standard deviation, at
    least ``SCALE_FLOOR`` times the largest (1 where every dimension is constant)."""
    s = np.asarray(std, dtype=np.float64)
    top = float(s.max()) if s.size else 0.0
    return np.maximum(s, SCALE_FLOOR * top) if top > 1e-12 else np.ones_like(s)


def displacement_features(
    observations: npt.NDArray[np.floating], std: npt.NDArray[np.floating], stride: int = 4
) -> F:
    """(..., H, obs_dim) raw -> (..., F) features."""
    obs = np.asarray(observations, dtype=np.float64)
    scale = std_scale(std)
    steps = np.arange(stride, obs.shape[-2], stride)
    if steps.size == 0:
        steps = np.array([obs.shape[-2] - 1])
    rel = (obs[..., steps, :] - obs[..., :1, :]) / scale
    return rel.reshape(*obs.shape[:-2], -1)


def segment_features(
    segments: npt.NDArray[np.floating], std: npt.NDArray[np.floating], stride: int = 4
) -> F:
    """(..., H, D) raw -> (..., F): absolute rows every ``stride`` steps in std units."""
    seg = np.asarray(segments, dtype=np.float64)
    scale = std_scale(std)
    return (seg[..., ::stride, :] / scale).reshape(*seg.shape[:-2], -1)


SKILL_FEATURE_SPACE = (
    "the states every {stride}th step, both as displacement from the segment start and as"
    " they are, in dataset std units"
)


def skill_features(
    observations: npt.NDArray[np.floating], std: npt.NDArray[np.floating], stride: int = 4
) -> F:
    """(..., H, obs_dim) raw -> (..., F): what a fresh skill classifier reads.

    Both how the states move from the first and where they are: a skill may be a motion
    (the same displacement from anywhere) or a place (the same region, reached from each
    start by a different path); displacements alone lose where a place skill goes, and a
    distance-based classifier on the states alone mostly sees where each segment starts.
    """
    obs = np.asarray(observations, dtype=np.float64)
    place = segment_features(obs, std, stride)
    return np.concatenate([displacement_features(obs, std, stride), place], axis=-1)


def roughness(observations: npt.NDArray[np.floating], std: npt.NDArray[np.floating]) -> float:
    """Mean absolute second difference of the states over time, in std units: how jagged
    a trajectory is (0 for a straight line at constant speed)."""
    obs = np.asarray(observations, dtype=np.float64) / std_scale(std)
    return float(np.abs(np.diff(obs, n=2, axis=-2)).mean())


def diversity(features: F, rng: np.random.Generator, pairs: int = 200) -> float:
    """Mean L2 distance over random pairs (i != j) of all trajectories of all skills."""
    n = features.shape[0]
    i = rng.integers(0, n, pairs)
    j = (i + rng.integers(1, n, pairs)) % n
    return float(np.linalg.norm(features[i] - features[j], axis=1).mean())


def skill_diversity(features: F, rng: np.random.Generator, pairs: int = 200) -> float:
    """Mean L2 distance between two different skills from the same start state.

    features: (K, M, F). Unlike ``diversity`` this ignores how start states differ, so it
    is zero when every skill does the same thing.
    """
    k, m = features.shape[:2]
    if k < 2:
        return 0.0
    s = rng.integers(0, m, pairs)
    a = rng.integers(0, k, pairs)
    b = (a + rng.integers(1, k, pairs)) % k
    return float(np.linalg.norm(features[a, s] - features[b, s], axis=1).mean())


def multimodality(
    features: F, labels: npt.NDArray[np.integer], rng: np.random.Generator, pairs: int = 20
) -> float:
    """Mean over classes of the mean L2 distance over random pairs inside the class."""
    values = []
    for label in np.unique(labels):
        members = features[labels == label]
        if len(members) > 1:
            values.append(diversity(members, rng, pairs))
    return float(np.mean(values)) if values else 0.0


def nearest_distance(query: F, reference: F, chunk: int = 512) -> F:
    """(Q,) distance of each query row to its nearest reference row."""
    ref_sq = (reference**2).sum(1)
    out = np.empty(query.shape[0])
    for a in range(0, query.shape[0], chunk):
        q = query[a : a + chunk]
        d2 = (q**2).sum(1)[:, None] - 2 * q @ reference.T + ref_sq[None, :]
        out[a : a + chunk] = np.sqrt(np.maximum(d2.min(axis=1), 0.0))
    return out


def in_distribution(
    generated: npt.NDArray[np.floating],
    real: npt.NDArray[np.floating],
    reference: npt.NDArray[np.floating],
    std: npt.NDArray[np.floating],
    obs_dim: int,
    stride: int = 4,
) -> dict[str, float]:
    """How far segments (N, H, D) lie from their nearest reference segment, generated
    against real: the mean distances and their ratio, then the ratio on the states alone
    and on the actions alone (which part leaves the data)."""

    def distances(cols: slice) -> tuple[float, float]:
        """(generated, real) mean distance on these columns, one reference per part."""
        ref = segment_features(reference[..., cols], std[cols], stride)
        gen, own = (
            float(nearest_distance(segment_features(x[..., cols], std[cols], stride), ref).mean())
            for x in (generated, real)
        )
        return gen, own

    gen, own = distances(slice(None))
    out = {
        "in_distribution": gen,
        "data_in_distribution": own,
        "in_distribution_ratio": gen / max(own, 1e-9),
    }
    for part, cols in (("states", slice(0, obs_dim)), ("actions", slice(obs_dim, None))):
        gen, own = distances(cols)
        out[f"in_distribution_ratio_{part}"] = gen / max(own, 1e-9)
    return out


def knn_predict(
    train_x: F, train_y: npt.NDArray[np.integer], query: F, k: int = 5
) -> npt.NDArray[np.int64]:
    """Majority label of the k nearest training rows (ties: the nearest wins)."""
    out = np.empty(query.shape[0], dtype=np.int64)
    tr_sq = (train_x**2).sum(1)
    for a in range(0, query.shape[0], 256):
        q = query[a : a + 256]
        d2 = (q**2).sum(1)[:, None] - 2 * q @ train_x.T + tr_sq[None, :]
        nearest = np.argsort(d2, axis=1)[:, :k]
        for row, idx in enumerate(nearest):
            votes = np.bincount(train_y[idx], minlength=int(train_y.max()) + 1)
            best = np.flatnonzero(votes == votes.max())
            out[a + row] = next(int(train_y[i]) for i in idx if int(train_y[i]) in best)
    return out


class SkillClassifier:
    """Which skill made a segment: a fresh multinomial logistic regression on standardised
    features, L2-regularised, fitted by a fixed number of full-batch gradient steps at the
    step the loss's curvature bound allows (early-stopped on correlated features; the same
    data give the same classifier). Rows with non-finite features are left out of the fit.

    Linear rather than nearest-neighbour: a 5-NN must find, among a few dozen start states,
    one whose segments lie nearer than any other skill's from a nearer start, so its score
    grows with the number of start states evaluated, while a linear map reads what a skill
    does wherever it starts.
    """

    def __init__(
        self, features: F, labels: npt.NDArray[np.integer], l2: float = 1e-2, steps: int = 500
    ) -> None:
        x = np.asarray(features, dtype=np.float64)
        finite = np.isfinite(x).all(axis=1)
        x, y = x[finite], np.asarray(labels, dtype=np.int64)[finite]
        if len(x) == 0:
            raise ValueError("no segment with finite features to fit a skill classifier on")
        self.mean, self.scale = x.mean(0), x.std(0) + 1e-8
        x = (x - self.mean) / self.scale
        n, d = x.shape
        self.classes = int(y.max()) + 1  # labels 0 .. classes - 1
        onehot = np.eye(self.classes)[y]
        # softmax cross-entropy has curvature at most X^T X / 2n (+ l2): 1 / that is safe;
        # at least 1 for the bias, whose curvature is at most 1/2 (constant features: 0)
        top = max(float(np.linalg.eigvalsh(x.T @ x / n)[-1]), 1.0)
        step = 1.0 / (0.5 * top + l2)
        w, b = np.zeros((d, self.classes)), np.zeros(self.classes)
        for _ in range(steps):
            g = (_softmax(x @ w + b) - onehot) / n
            w -= step * (x.T @ g + l2 * w)
            b -= step * g.sum(0)
        self.weights, self.bias = w, b

    def predict(self, query: F) -> npt.NDArray[np.int64]:
        x = (np.asarray(query, dtype=np.float64) - self.mean) / self.scale
        return np.asarray((x @ self.weights + self.bias).argmax(axis=1), dtype=np.int64)


def _softmax(logits: F) -> F:
    e = np.exp(logits - logits.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


def heldout_accuracy(
    features: F,
    labels: npt.NDArray[np.integer],
    groups: npt.NDArray[np.integer],
    repeats: int = 5,
) -> float:
    """Accuracy of fresh skill classifiers on start states they were not fitted on:
    ``repeats`` times, the start states split in half at random, a classifier fitted on
    each half scores the other, and the accuracies are averaged.

    ``groups`` (the start-state index of each segment) keeps every start state on one side,
    so the classifier must recognise the skill's behaviour, not the start. Both folds and
    several splits because one split of a few dozen starts is noisy.
    """
    unique = np.unique(groups)
    if len(unique) < 2:
        return float("nan")
    scores = []
    for seed in range(repeats):
        half = np.random.default_rng(seed).permutation(unique)[: len(unique) // 2]
        test = np.isin(groups, half)
        for held in (test, ~test):
            pred = SkillClassifier(features[~held], labels[~held]).predict(features[held])
            scores.append(float((pred == labels[held]).mean()))
    return float(np.mean(scores))
