"""didi finetune on tiny skills: z only for a library, all parameters for a single policy."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import didi_cli
from conftest import Result, copy_trained
from didi_cli.store import Store
from helpers import TINY_SKILLS

Didi = Callable[..., Result]


@pytest.fixture
def library(trained: Path, store: Path) -> str:
    """The session's 3 tiny skills on push-t-mix, in this test's store."""
    copy_trained(trained, store, ("dataset", "prior", "skills"))
    return "skills/push-t-mix@v1"


def train(didi: Didi, prior: str, *extra: str) -> str:
    out = didi("train-skills", "--prior", prior, "--steps", "4", "--json", *extra, *TINY_SKILLS)
    assert out.code == 0, out.stderr
    return str(out.json()["artifact"])


@pytest.mark.parametrize(
    ("mode", "budget"), [("rl", ("--episodes", "3")), ("il", ("--demos", "2"))]
)
def test_tuning_z_publishes_a_schedule_per_task(
    didi: Didi, store: Path, library: str, mode: str, budget: tuple[str, str]
) -> None:
    skills = library
    out = didi(
        "finetune", skills, "--task", "push-t", "--tasks", "2", "--mode", mode, *budget,
        "--set", "z_fit_steps=3", "--set", "z_every=100", "--json",
    )  # fmt: skip
    assert out.code == 0, out.stderr
    report = out.json()
    metrics = report["metrics"]
    assert metrics["tasks"] == 2 and 0.0 <= metrics["success_rate"] <= 1.0
    artifact = Store(store).resolve(report["artifact"])
    z = np.load(artifact.file("z.npy"))
    assert z.shape == (2, 3, 3)  # 300 steps: three pieces of 100, each a vector of 3
    if mode == "rl":  # the first tries are the learned skills themselves
        assert metrics["episodes_used_mean"] <= 3
        assert np.allclose(z.sum(axis=2), 1.0) and (z == z[:, :1]).all()
    results = json.loads(artifact.file("results.json").read_text())
    assert np.allclose(np.array([r["z"] for r in results]), z, atol=1e-5)


MIXTURE = ("--set", "modes=3", "--set", "history=2", "--set", "mixture_hidden=16")


@pytest.mark.parametrize("kind", ["regressed", "mixture"])
def test_a_single_policy_is_tuned_whole(didi: Didi, store: Path, prior: str, kind: str) -> None:
    single = train(didi, prior, "--set", "method=single", *(MIXTURE if kind == "mixture" else ()))
    lib = didi_cli.load_skills(single, store=store)
    assert lib.num_skills == 1  # a mixture's modes are not skills: its gate picks one
    obs = np.array([300.0, 300.0, 256.0, 256.0, 0.0])
    assert lib.act(obs).shape == (2,) and lib.controller().act(obs).shape == (2,)
    out = didi(
        "finetune", single, "--task", "push-t:1", "--mode", "il", "--demos", "1",
        "--set", "fit_steps=2", "--json",
    )  # fmt: skip
    assert out.code == 0, out.stderr
    artifact = Store(store).resolve(out.json()["artifact"])
    assert artifact.manifest.config["tune"] == "policy"
    assert "policy.pt" in artifact.manifest.files
    refused = didi("finetune", single, "--task", "push-t", "--tune", "z")
    assert refused.code == 2 and "tuning z changes nothing" in refused.stderr


def test_bad_tasks_fail_in_one_line(didi: Didi, store: Path, library: str) -> None:
    skills = library
    unknown = didi("finetune", skills, "--task", "push-x")
    assert unknown.code == 2 and "not a downstream task" in unknown.stderr
    other_shape = didi("finetune", skills, "--task", "push-f")
    assert other_shape.code == 2 and "not didi/PushF-v0" in other_shape.stderr
    whole = didi("finetune", skills, "--task", "push-t", "--tune", "policy")
    assert whole.code == 2 and "tunes one policy" in whole.stderr
    too_far = didi("finetune", skills, "--task", "push-t:9", "--tasks", "3")
    assert too_far.code == 2 and "task 9 is out of range" in too_far.stderr
    assert Store(store).list("finetune") == []
