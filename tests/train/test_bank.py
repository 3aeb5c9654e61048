"""The bank of prior samples: drawn once per prior and settings, then kept."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
import torch

from conftest import Result
from didi_cli.models.diffusion import DiffusionPrior
from didi_cli.store import Store
from helpers import TINY_SKILLS

Didi = Callable[..., Result]


def _train(didi: Didi, prior: str, name: str, *extra: str) -> Result:
    result = didi("train-skills", "--prior", prior, "--skills", "3", "--steps", "4",
                  "--name", name, "--json", *TINY_SKILLS, *extra)  # fmt: skip
    assert result.code == 0, result.stderr
    return result


def _policy(store: Path, name: str) -> dict[str, torch.Tensor]:
    path = Store(store).resolve(f"skills/{name}").file("policy.pt")
    return torch.load(path, weights_only=True)


def test_a_second_run_on_the_prior_loads_the_bank_and_trains_the_same(
    didi: Didi, store: Path, prior: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    _train(didi, prior, "first")
    kept = sorted((store / ".banks").glob("*.pt"))
    assert len(kept) == 2  # the training bank and the validation bank

    def no_sampling(*args: object, **kwargs: object) -> None:
        raise AssertionError("the kept bank must be loaded, not drawn")

    with monkeypatch.context() as patch:
        patch.setattr(DiffusionPrior, "sample", no_sampling)
        _train(didi, prior, "second")
    first, second = _policy(store, "first"), _policy(store, "second")
    assert all(torch.equal(first[k], second[k]) for k in first)
    # other settings, another bank; a damaged one is drawn again, to the same weights
    _train(didi, prior, "third", "--set", "bank_samples=4")
    assert len(list((store / ".banks").glob("*.pt"))) == 4
    for path in kept:
        path.write_bytes(b"not a bank")
    _train(didi, prior, "fourth")
    fourth = _policy(store, "fourth")
    assert all(torch.equal(first[k], fourth[k]) for k in first)
    assert all(path.read_bytes() != b"not a bank" for path in kept)  # drawn again and kept


def test_a_store_that_cannot_keep_the_bank_only_loses_the_saving(
    didi: Didi, store: Path, prior: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    save = torch.save

    def full_disk(obj: object, path: object, *args: object, **kwargs: object) -> None:
        if ".banks" not in str(path):  # the artifact's own files are written as ever
            return save(obj, path, *args, **kwargs)  # type: ignore[arg-type]
        Path(str(path)).write_bytes(b"half")  # torch leaves a partial file, then fails
        raise RuntimeError("[enforce fail at inline_container.cc] unexpected pos")

    monkeypatch.setattr(torch, "save", full_disk)
    _train(didi, prior, "unkept")
    assert list((store / ".banks").iterdir()) == []  # nothing half-written left behind
