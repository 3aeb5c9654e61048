"""Every kind of artifact can be made from Python, without the command line."""

from __future__ import annotations

from pathlib import Path

from conftest import copy_trained
from didi_cli.data.fetch import fetch
from didi_cli.eval.evaluate import EvalConfig
from didi_cli.eval.interpolate import InterpolateConfig
from didi_cli.eval.stitch import StitchConfig
from didi_cli.finetune.search import FinetuneConfig
from didi_cli.models.diffusion import PriorConfig
from didi_cli.report.publish import (
    publish_comparison,
    publish_evaluation,
    publish_finetune,
    publish_interpolation,
    publish_stitch,
)
from didi_cli.skills.config import SkillConfig
from didi_cli.store import Store
from didi_cli.train.didi import train_skills
from didi_cli.train.prior import train_prior

TINY = {"horizon": 8, "channels": 8, "dim_mults": (1, 2), "diffusion_steps": 10,
        "batch_size": 16, "val_every": 5, "checkpoint_every": 5}  # fmt: skip


def test_datasets_priors_and_skills_from_python(tmp_path: Path) -> None:
    store = Store(tmp_path / "store")
    dataset = fetch(store, "push-t-mix", sets=("episodes=6",)).artifact
    prior = train_prior(store, dataset, PriorConfig(steps=3, **TINY), device="cpu")
    config = SkillConfig(skills=2, steps=2, channels=8, dim_mults=(1, 2), disc_hidden=16,
                         idm_steps=5, bank_states=16, batch_size=16)  # fmt: skip
    skills = train_skills(store, prior, config, device="cpu")
    assert [a.manifest.kind for a in (dataset, prior, skills)] == ["dataset", "prior", "skills"]
    assert skills.has_file("policy.pt") and prior.has_file("model.pt")


def test_every_measurement_publishes_from_python(trained: Path, tmp_path: Path) -> None:
    root = tmp_path / "store"
    copy_trained(trained, root, ("dataset", "prior", "skills"))
    store = Store(root)
    skills = store.resolve("skills/push-t-mix")
    evaluation, result = publish_evaluation(store, skills, EvalConfig(episodes=1, repeats=2))
    assert evaluation.ref == "evaluation/push-t-mix@v1" and evaluation.has_file("skills.png")
    assert evaluation.manifest.metrics == result.metrics
    compared = publish_comparison(store, [skills, skills], EvalConfig(episodes=0, repeats=2))
    assert compared.artifact.manifest.kind == "comparison" and len(compared.evaluations) == 2
    stitched, _ = publish_stitch(store, skills, "0:12,1:12",
                                 StitchConfig(episodes=1, reference_episodes=2))  # fmt: skip
    assert stitched.manifest.kind == "stitch" and stitched.has_file("stitch.png")
    blended, _ = publish_interpolation(store, skills, 0, 1, 3, InterpolateConfig(episodes=1))
    assert blended.manifest.kind == "interpolation" and blended.has_file("report.json")
    tuned, run = publish_finetune(store, skills, "push-t:0", FinetuneConfig(episodes=2),
                                  tasks=1)  # fmt: skip
    assert tuned.manifest.kind == "finetune" and tuned.has_file("z.npy")
    assert tuned.manifest.metrics == run.metrics
