"""Artifacts reload from themselves alone, also ones written by older didi."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from didi_cli.skills import Skills, load_skills
from didi_cli.skills.config import ABSENT_MEANS, skills_record
from didi_cli.skills.load import load_discriminator, load_executor, load_prior
from didi_cli.store import Store

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "store-cc6398e"


@pytest.fixture
def old_store(tmp_path: Path) -> Store:
    shutil.copytree(FIXTURE, tmp_path / "store")
    return Store(tmp_path / "store")


def test_artifacts_written_by_older_didi_load_and_act_as_they_did(old_store: Store) -> None:
    expected = json.loads((old_store.root / "expected.json").read_text())
    obs = np.asarray(expected["observations"], np.float32)
    skills = load_skills("skills/push-t-mix", store=old_store.root)
    assert isinstance(skills, Skills) and skills.num_skills == 2
    assert skills.executor is not None  # act_by = inverse-dynamics, from its manifest
    for k in range(skills.num_skills):
        np.testing.assert_allclose(skills.act(obs, k), expected["actions"][k], rtol=1e-5, atol=1e-4)
        np.testing.assert_allclose(
            skills.plan(obs[0], k), expected["plans"][k], rtol=1e-5, atol=1e-4
        )
    prior = load_prior(old_store.resolve("prior/push-t-mix"))
    torch.manual_seed(0)
    state = prior.normalizer.normalize_leading(torch.as_tensor(obs))
    sample = prior.normalizer.unnormalize(prior.sample(state)).numpy()
    np.testing.assert_allclose(sample, expected["prior_sample"], rtol=1e-5, atol=1e-4)
    for artifact in old_store.list():
        old_store.resolve(artifact.ref).verify()


def test_a_key_an_artifact_lacks_means_what_didi_did_before_it(old_store: Store) -> None:
    artifact = old_store.resolve("skills/push-t-mix")
    config = {k: v for k, v in artifact.manifest.config.items() if k not in ABSENT_MEANS}
    record = skills_record(config)
    assert (record.act_by, record.policy_residual, record.disc_feature) == (
        "plan", False, "displacement",
    )  # fmt: skip
    manifest = json.loads((artifact.path / "manifest.json").read_text())
    manifest["config"] = {**config, "a_key_since_removed": 1}
    (artifact.path / "manifest.json").write_text(json.dumps(manifest))
    reloaded = old_store.resolve("skills/push-t-mix")
    assert load_executor(reloaded) is None  # acts by the plan's actions, as it was trained
    assert load_discriminator(reloaded).feature == "displacement"
