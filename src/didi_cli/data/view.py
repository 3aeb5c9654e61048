"""A dataset artifact's episodes, split by whole episodes into training and validation.

The split is a function of the dataset, ``val_fraction`` and the seed alone, so every
stage after the prior (skills, evaluation, fine-tuning) recovers the prior's split from
the prior's config.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from didi_cli.data.episodes import Episodes, read_episodes
from didi_cli.data.windows import split_episodes
from didi_cli.errors import UsageError
from didi_cli.store import Artifact, Store

DATA_FILE = "data.h5"


@dataclass(frozen=True)
class DatasetView:
    """A dataset artifact's episodes, split by whole episodes."""

    artifact: Artifact
    episodes: Episodes
    train_ids: np.ndarray
    val_ids: np.ndarray

    @property
    def env_id(self) -> str | None:
        env = self.artifact.manifest.info.get("env")
        return str(env) if env else None


def open_dataset(
    artifact: Artifact, val_fraction: float, seed: int, *, rewards: bool = True
) -> DatasetView:
    """The dataset's episodes, split; refuses a split that leaves training the smaller part.
    rewards=False leaves the rewards unread (``read_episodes``)."""
    if artifact.manifest.kind != "dataset":
        raise UsageError(
            f"{artifact.ref} is a {artifact.manifest.kind}, not a dataset",
            hint="pass --dataset dataset/NAME",
        )
    episodes = read_episodes(artifact.file(DATA_FILE), rewards=rewards)
    train_ids, val_ids = split_episodes(episodes.num_episodes, val_fraction, seed)
    if len(train_ids) < len(val_ids):
        raise UsageError(
            f"val_fraction {val_fraction} leaves {len(train_ids)} training episode(s) of "
            f"{episodes.num_episodes} (validation takes {len(val_ids)})",
            hint="use val_fraction <= 0.5, or 0 to train on every episode",
        )
    return DatasetView(artifact, episodes, train_ids, val_ids)


def trained_on(store: Store, artifact: Artifact) -> DatasetView:
    """The dataset a skills artifact was trained on, split as its prior split it."""
    prior = store.resolve(str(artifact.manifest.config["prior"]))
    dataset = store.resolve(str(artifact.manifest.config["dataset"]))
    c = prior.manifest.config
    return open_dataset(dataset, float(c["val_fraction"]), int(c["seed"]))
