"""Discovery on data nobody tuned it on: a small suite-goals mixture (four goals from
shared starts) through the default pipeline, failing when the skills collapse onto fewer
goals. With each skill taking its own nearest bank sample the skills pair up on two goals
at these sizes; with the matched bank (the default) they part."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from conftest import Result

TINY = ("--set", "channels=16")


def test_the_default_skills_part_onto_separate_goals(
    store: Path, didi: Callable[..., Result]
) -> None:
    one = ("--threads", "1")
    steps = [
        ("fetch-data", "suite-goals", "--set", "episodes=120"),
        ("train-prior", "--dataset", "dataset/suite-goals", "--steps", "600", *TINY,
         "--set", "val_every=600", *one),
        ("train-skills", "--prior", "prior/suite-goals", "--skills", "4", "--steps", "400",
         *TINY, "--set", "bank_states=256", "--set", "act_by=plan", *one),
    ]  # fmt: skip
    for args in steps:
        result = didi(*args)
        assert result.code == 0, result.stderr
    assert "came out alike" not in result.stderr
    result = didi("evaluate", "skills/suite-goals", "--starts", "initial", "--episodes", "0",
                  "--set", "video=none", "--json", *one)  # fmt: skip
    assert result.code == 0, result.stderr
    metrics = result.json()["metrics"]
    # three of the four goals at least (collapsed skills follow two), told apart
    assert metrics["mode_coverage"] >= 0.75, metrics
    assert metrics["discriminability"] >= 0.9, metrics
