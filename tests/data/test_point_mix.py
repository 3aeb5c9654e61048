"""The point-mix generator and the discovery suite: sizes, seeds, shares, separable strategies."""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import numpy.typing as npt
import pytest
from pydantic import ValidationError

from conftest import Result
from didi_cli.data.episodes import Episodes, EvalLabels
from didi_cli.data.generators import GENERATORS
from didi_cli.data.generators.point_mix import (
    PointMixConfig,
    generate_point_mix,
    strategy_counts,
)
from didi_cli.store import Store

F64 = npt.NDArray[np.float64]
ROOT = Path(__file__).resolve().parents[2]
SUITE = {
    name: entry
    for name, entry in tomllib.loads((ROOT / "datasets.toml").read_text()).items()
    if name.startswith("suite-")
}
# name -> (strategies, observation size, action size)
SIZES = {
    "suite-goals": (4, 4, 2),
    "suite-paths": (3, 4, 2),
    "suite-cycles": (4, 4, 2),
    "suite-speeds": (3, 2, 1),
    "suite-highdim": (5, 20, 2),
    "suite-uneven": (8, 4, 2),
}


@pytest.fixture(scope="module")
def suite() -> dict[str, tuple[PointMixConfig, Episodes, EvalLabels]]:
    out = {}
    for name, entry in SUITE.items():
        config = PointMixConfig(**entry["params"])
        out[name] = (config, *generate_point_mix(config))
    return out


def _episode_modes(episodes: Episodes, labels: EvalLabels) -> npt.NDArray[np.int64]:
    starts = episodes.episode_starts
    for s in episodes.episode_slices():  # one strategy per episode
        assert (labels.mode[s] == labels.mode[s.start]).all()
    return labels.mode[starts]


def _features(episodes: Episodes, dims: int, embedded: bool) -> F64:
    """Per episode (E, F): final and mean state, early speed, angular momentum, radius.

    A rotation keeps a goal's final state apart from another's, so embedded states use
    the state features alone; the physical ones need positions and velocities as such.
    """
    rows = []
    for s in episodes.episode_slices():
        obs = episodes.observations[s].astype(np.float64)
        feats = [obs[-1], obs.mean(axis=0)]
        if not embedded:
            x, v = obs[:, :dims], obs[:, dims:]
            early = float(np.linalg.norm(v[5:20], axis=1).mean())
            spin = float((x[:, 0] * v[:, -1] - x[:, -1] * v[:, 0]).mean()) if dims > 1 else 0.0
            radius = float(np.linalg.norm(x[len(x) // 2 :], axis=1).mean())
            feats.append(np.array([early, spin, radius]))
        rows.append(np.concatenate(feats))
    return np.asarray(rows)


def _linear_accuracy(features: F64, modes: npt.NDArray[np.int64], k: int) -> float:
    """Held-out accuracy of linear discriminant analysis (class means, one shared and
    slightly shrunk covariance), trained on the first 2/3 of the episodes."""
    split = 2 * len(modes) // 3
    x, y = features[:split], modes[:split]
    means = np.stack([x[y == c].mean(axis=0) for c in range(k)])
    centred = x - means[y]
    cov = centred.T @ centred / len(x)
    cov += 1e-3 * np.trace(cov) / len(cov) * np.eye(len(cov))
    precision_means = np.linalg.solve(cov, means.T)  # (F, k)
    bias = -0.5 * np.sum(means.T * precision_means, axis=0) + np.log(np.bincount(y) / len(y))
    predicted = (features[split:] @ precision_means + bias).argmax(axis=1)
    return float((predicted == modes[split:]).mean())


def test_registry_maps_the_name_and_the_suite_is_complete() -> None:
    config_cls, generate = GENERATORS["point-mix"]
    assert config_cls is PointMixConfig and generate is generate_point_mix
    assert set(SUITE) == set(SIZES)
    for entry in SUITE.values():
        assert entry["format"] == "generated" and "env" not in entry and entry["description"]


def test_config_is_strict() -> None:
    with pytest.raises(ValidationError):
        PointMixConfig(variant="spirals")  # type: ignore[arg-type]
    with pytest.raises(ValidationError, match="dims >= 2"):
        PointMixConfig(variant="cycles", dims=1)
    with pytest.raises(ValidationError, match="state_dim"):
        PointMixConfig(state_dim=3)
    with pytest.raises(ValidationError, match="low <= high"):
        PointMixConfig(steps=(50, 40))
    with pytest.raises(ValidationError):
        PointMixConfig(strategies=9)


@pytest.mark.parametrize("name", list(SIZES))
def test_every_variant_has_its_sizes_and_all_strategies(
    name: str, suite: dict[str, tuple[PointMixConfig, Episodes, EvalLabels]]
) -> None:
    config, episodes, labels = suite[name]
    k, obs_dim, act_dim = SIZES[name]
    assert (episodes.obs_dim, episodes.act_dim, episodes.num_episodes) == (obs_dim, act_dim, 300)
    assert len(labels.names) == len(set(labels.names)) == k
    lengths = np.diff(np.concatenate([[0], episodes.episode_ends]))
    assert lengths.min() >= config.steps[0] and lengths.max() <= config.steps[1]
    assert episodes.timeouts.sum() == 300 and not episodes.terminals.any()
    modes = _episode_modes(episodes, labels)
    np.testing.assert_array_equal(np.bincount(modes, minlength=k), strategy_counts(config))
    assert (strategy_counts(config) > 0).all()
    # the commanded acceleration is what moves the point: v' = v + a dt
    if config.state_dim == 0:
        d, first = config.dims, episodes.episode_slices()[0]
        obs, act = episodes.observations[first], episodes.actions[first]
        np.testing.assert_allclose(obs[1:, d:], obs[:-1, d:] + act[:-1] * config.dt, atol=1e-5)


def test_uneven_shares_follow_the_frequency_ratio(
    suite: dict[str, tuple[PointMixConfig, Episodes, EvalLabels]],
) -> None:
    config, episodes, labels = suite["suite-uneven"]
    counts = np.bincount(_episode_modes(episodes, labels))
    weights = config.frequency_ratio ** np.arange(8)
    assert np.abs(counts - 300 * weights / weights.sum()).max() < 1.0
    assert (np.diff(counts) <= 0).all() and 0.02 <= counts[-1] / 300 <= 0.04
    assert strategy_counts(PointMixConfig(episodes=10, strategies=3)).tolist() == [4, 3, 3]


@pytest.mark.parametrize("name", list(SIZES))
def test_the_strategies_are_separable_from_the_episodes(
    name: str, suite: dict[str, tuple[PointMixConfig, Episodes, EvalLabels]]
) -> None:
    config, episodes, labels = suite[name]
    features = _features(episodes, config.dims, embedded=config.state_dim > 0)
    accuracy = _linear_accuracy(features, _episode_modes(episodes, labels), config.strategies)
    assert accuracy > 0.9, accuracy


def test_starts_do_not_reveal_the_strategy(
    suite: dict[str, tuple[PointMixConfig, Episodes, EvalLabels]],
) -> None:
    _, episodes, labels = suite["suite-goals"]
    starts = episodes.observations[episodes.episode_starts].astype(np.float64)
    accuracy = _linear_accuracy(starts, _episode_modes(episodes, labels), 4)
    assert accuracy < 0.5, accuracy  # chance is 0.25


@pytest.mark.parametrize("variant", ["goals", "paths", "cycles", "speeds"])
def test_same_seed_same_bytes_and_a_new_seed_a_new_layout(variant: str) -> None:
    config = PointMixConfig(variant=variant, episodes=40, strategies=4, dims=2, state_dim=6)
    (a, la), (b, lb) = generate_point_mix(config), generate_point_mix(config)
    for key in ("observations", "actions", "rewards", "terminals", "timeouts"):
        assert getattr(a, key).tobytes() == getattr(b, key).tobytes(), key
    assert la.mode.tobytes() == lb.mode.tobytes() and la.names == lb.names
    other, _ = generate_point_mix(config.model_copy(update={"seed": 123}))
    assert a.observations.shape != other.observations.shape or not np.allclose(
        a.observations, other.observations
    )
    if variant in ("goals", "paths"):  # the layout itself moves: a fresh variant
        flat = generate_point_mix(config.model_copy(update={"state_dim": 0}))
        fresh = generate_point_mix(config.model_copy(update={"state_dim": 0, "seed": 123}))
        for k in range(4):
            mean_paths = [
                np.mean([eps.observations[s][:, :2].mean(axis=0) for s in _of(eps, lab, k)], 0)
                for eps, lab in (flat, fresh)
            ]
            assert np.linalg.norm(mean_paths[0] - mean_paths[1]) > 0.2


def _of(episodes: Episodes, labels: EvalLabels, k: int) -> list[slice]:
    return [s for s in episodes.episode_slices() if labels.mode[s.start] == k]


def test_progress_is_reported_after_each_episode() -> None:
    calls: list[tuple[int, int]] = []
    generate_point_mix(PointMixConfig(episodes=3), progress=lambda d, t: calls.append((d, t)))
    assert calls == [(1, 3), (2, 3), (3, 3)]


def test_fetch_data_publishes_the_suite_with_its_labels(
    didi: Callable[..., Result], store: Path
) -> None:
    result = didi("fetch-data", "suite-goals", "--json")
    assert result.code == 0, result.stderr
    obj = result.json()
    assert obj["artifact"] == "dataset/suite-goals@v1"
    assert obj["metrics"]["modes"] == 4 and obj["metrics"]["episodes"] == 300
    assert obj["metrics"]["obs_dim"] == 4
    path = Store(store).resolve(obj["artifact"]).file("data.h5")
    with h5py.File(path) as f:
        assert f["infos/mode"].shape == f["observations"].shape[:1]
        default = f["observations"][()]
    fresh = didi("fetch-data", "suite-goals", "--seed", "123", "--json")
    assert fresh.code == 0, fresh.stderr
    with h5py.File(Store(store).resolve(fresh.json()["artifact"]).file("data.h5")) as f:
        assert f["observations"].shape != default.shape or not np.allclose(
            f["observations"][()], default
        )
    listed = didi("fetch-data", "--list", "--json").json()["datasets"]
    assert set(SIZES) <= {d["name"] for d in listed}
