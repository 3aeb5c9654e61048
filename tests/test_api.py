"""The Python API: each stage as a function publishes what its command publishes."""

from __future__ import annotations

from pathlib import Path

import pytest

import didi_cli as didi
from didi_cli.errors import UsageError

TINY_PRIOR = {"horizon": 8, "channels": 8, "dim_mults": [1, 2], "diffusion_steps": 10}
SMALL = {"batch_size": 16, "val_every": 5, "checkpoint_every": 5}
TINY_SKILLS = {"channels": 8, "dim_mults": [1, 2], "disc_hidden": 16, "target_steps": 2,
               "idm_steps": 20, "bank_states": 64}  # fmt: skip


def test_every_stage_is_a_function_over_the_same_store(tmp_path: Path) -> None:
    store = tmp_path / "store"
    data = didi.fetch_data("push-t-mix", store=store, episodes=8, seed=3)
    assert data.ref == "dataset/push-t-mix@v1" and data.metrics["episodes"] == 8
    assert data.manifest.config["episodes"] == 8 and data.manifest.config["seed"] == 3
    prior = didi.train_prior(data, steps=10, **TINY_PRIOR, **SMALL)  # in data's store
    assert prior.ref == "prior/push-t-mix@v1" and prior.metrics["steps"] == 10
    skills = didi.train_skills(
        "prior/push-t-mix", store=store, skills=3, steps=4, **TINY_SKILLS, **SMALL
    )
    assert skills.manifest.config["skills"] == 3
    report = didi.evaluate(skills, samples=4, episodes=1, max_steps=8)
    assert report.ref == "evaluation/push-t-mix@v1"
    assert {"discriminability", "diversity", "success_rate"} <= set(report.metrics)
    stitched = didi.stitch(skills, "0:8,1:8", store=store, episodes=2)
    assert stitched.manifest.kind == "stitch"
    blended = didi.interpolate(skills, 0, 1, steps=3, store=store, episodes=2)
    assert blended.manifest.kind == "interpolation"
    # the CLI reads the same store: the artifacts are the commands' own
    acting = didi.load_skills(skills.ref, store=store)
    assert acting.num_skills == 3


def test_a_bad_setting_is_the_cli_error(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="no_such_key"):
        didi.train_prior("dataset/x", store=tmp_path, no_such_key=1)
