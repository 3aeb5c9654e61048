"""--logger: the curves of a run people watch, in TensorBoard, wandb or MLflow, besides the
metrics.csv every run writes; kept outside the run directory, continued by --resume and by
didi evaluate."""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

from conftest import Result, copy_trained
from didi_cli import progress
from didi_cli.errors import UsageError
from didi_cli.progress import Advance
from didi_cli.store import Store
from didi_cli.train.loggers import flat_params, require, tensorboard_dir
from didi_cli.train.loop import hold_run, read_metrics, train
from helpers import TINY_PRIOR, TINY_SKILLS
from train.tiny import TinyObjective

Didi = Callable[..., Result]
CONFIG = {"learning_rate": 0.1, "dim_mults": [1, 2], "guide": None, "fast": True}


class _Killed(Exception):
    """Stands in for kill -9: the loop writes no checkpoint of its own for it."""


@contextmanager
def _killed_at(step: int) -> Iterator[None]:
    @contextmanager
    def display(description: str, total: int | None, unit: str) -> Iterator[Advance]:
        def advance(done: int, metrics: Mapping[str, float] | None = None) -> None:
            if done == step:
                raise _Killed

        yield advance

    previous = progress.listen(display)
    try:
        yield
    finally:
        progress.listen(previous)


def _run(directory: Path, logger: str = "csv", *, resume: bool = False, steps: int = 6) -> None:
    with hold_run(directory):
        train(TinyObjective(), directory=directory, config=CONFIG, steps=steps, checkpoint_every=2,
              val_every=100, resume=resume, fresh=False, log_every=1, logger=logger)  # fmt: skip


def _run_id(directory: Path) -> str:
    return str(json.loads((directory / "run.json").read_text())["run_id"])


def _scalars(events: Path) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(events))
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def test_csv_is_the_default_and_writes_nothing_else(tmp_path: Path) -> None:
    directory = tmp_path / ".runs" / "prior-x"
    _run(directory)
    assert [r[0] for r in read_metrics(directory / "metrics.csv")] == [1, 2, 3, 4, 5, 6]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".runs"]  # no logs/
    assert sorted(p.name for p in directory.iterdir()) == [
        "checkpoint.pt",
        "metrics.csv",
        "run.json",
    ]


def test_an_unknown_logger_is_refused() -> None:
    with pytest.raises(UsageError, match=r"unknown logger 'neptune': use csv \| tensorboard"):
        require("neptune")


def test_a_resumed_tensorboard_curve_does_not_go_back(tmp_path: Path) -> None:
    pytest.importorskip("tensorboard")
    whole = tmp_path / "whole" / ".runs" / "prior-x"
    _run(whole, "tensorboard")
    cut = tmp_path / "cut" / ".runs" / "prior-x"
    with _killed_at(3), pytest.raises(_Killed):  # after the checkpoint of step 2
        _run(cut, "tensorboard")
    events = tensorboard_dir(tmp_path / "cut", "prior-x", _run_id(cut))
    assert [s for s, _ in _scalars(events)["loss"]] == [1, 2, 3]  # step 3 got out first
    _run(cut, "tensorboard", resume=True)

    curve = _scalars(events)["loss"]
    assert [s for s, _ in curve] == [1, 2, 3, 4, 5, 6]  # step 3 once: the replay hid the first
    csv = read_metrics(cut / "metrics.csv")
    assert [(s, pytest.approx(v, rel=1e-5)) for s, v in curve] == [(s, v) for s, _, v in csv]
    uninterrupted = _scalars(tensorboard_dir(tmp_path / "whole", "prior-x", _run_id(whole)))
    assert curve == uninterrupted["loss"]
    assert [p.name for p in (tmp_path / "cut" / ".logs" / "prior-x").iterdir()] == [events.name]


def test_tensorboard_curves_outlive_the_run_and_take_the_evaluation(
    didi: Didi, store: Path, prior: str
) -> None:
    pytest.importorskip("tensorboard")
    trained = didi("train-skills", "--prior", prior, "--name", "tb", "--skills", "2",
                   "--steps", "10", *TINY_SKILLS, "--logger", "tensorboard", "--json")  # fmt: skip
    assert trained.code == 0, trained.stderr
    assert trained.json()["artifact"] == "skills/tb@v1"
    assert trained.stderr.count(f"tensorboard --logdir {store.resolve() / '.logs'}") == 1
    assert not (store / ".runs" / "skills-tb").exists()  # published: the run directory went
    skills = Store(store).resolve("skills/tb")
    assert not skills.path.joinpath("tensorboard").exists()
    events = tensorboard_dir(store, "skills-tb", skills.manifest.info["run_id"])
    curves = _scalars(events)
    assert [s for s, _ in curves["val/diversity"]] == [5, 10]

    ev = didi("evaluate", "skills/tb", "--samples", "4", "--episodes", "0", "--json",
              "--logger", "tensorboard")  # fmt: skip
    assert ev.code == 0, ev.stderr
    metrics = ev.json()["metrics"]
    assert isinstance(metrics, dict) and metrics
    curves = _scalars(events)  # the same run: training's curves and the evaluation
    assert [s for s, _ in curves["val/diversity"]] == [5, 10]
    for key, value in metrics.items():
        assert curves[f"eval/{key}"] == [(10, pytest.approx(value, rel=1e-6, abs=1e-6))]


@pytest.mark.parametrize(
    ("logger", "module"),
    [("tensorboard", "torch.utils.tensorboard"), ("wandb", "wandb"), ("mlflow", "mlflow")],
)
def test_a_missing_backend_is_one_line_and_leaves_no_run(
    didi: Didi, store: Path, prior: str, monkeypatch: pytest.MonkeyPatch, logger: str, module: str
) -> None:
    monkeypatch.setitem(sys.modules, module, None)  # its import fails, installed or not
    for command in (
        ("train-prior", "--dataset", "dataset/push-t-mix", *TINY_PRIOR, "--logger", logger),
        ("train-skills", "--prior", prior, *TINY_SKILLS),  # through DIDI_LOGGER
    ):
        monkeypatch.setenv("DIDI_LOGGER", logger)
        out = didi(*command, "--name", "gone")
        assert out.code == 2
        assert out.stderr.strip().count("\n") == 0
        assert f'pip install "didi-cli[{logger}]"' in out.stderr
        assert sorted(p.name for p in store.iterdir()) == ["dataset", "prior"]  # no run, no logs


def test_evaluate_refuses_a_missing_backend_before_it_evaluates(
    didi: Didi, store: Path, trained: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    copy_trained(trained, store, ("dataset", "prior", "skills"))
    monkeypatch.setitem(sys.modules, "wandb", None)
    out = didi("evaluate", "skills/push-t-mix", "--logger", "wandb")
    assert out.code == 2 and 'pip install "didi-cli[wandb]"' in out.stderr
    assert not (store / "evaluation").exists()


def test_wandb_offline_names_the_run_by_its_id_and_evaluate_continues_it(
    didi: Didi, store: Path, prior: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    monkeypatch.delenv("WANDB_DIR", raising=False)  # then the store's logs/ holds its files
    out = didi("train-skills", "--prior", prior, "--name", "wb", "--skills", "2", "--steps", "4",
               *TINY_SKILLS, "--logger", "wandb", "--json")  # fmt: skip
    assert out.code == 0, out.stderr
    assert out.json()["artifact"] == "skills/wb@v1"  # wandb printed nothing on stdout
    run_id = Store(store).resolve("skills/wb").manifest.info["run_id"]
    (first,) = (store / ".logs" / "wandb").glob(f"offline-run-*-{run_id}/run-{run_id}.wandb")
    assert b"val/diversity" in first.read_bytes()

    ev = didi("evaluate", "skills/wb", "--samples", "4", "--episodes", "0", "--json",
              "--logger", "wandb")  # fmt: skip
    assert ev.code == 0, ev.stderr
    assert ev.json()["artifact"] == "evaluation/wb@v1"
    # offline, a resumed run is a second folder with the same wandb run id
    files = list((store / ".logs" / "wandb").glob(f"offline-run-*-{run_id}*/run-{run_id}.wandb"))
    assert len(files) == 2
    assert any(b"eval/diversity" in f.read_bytes() for f in files)


def test_mlflow_tags_the_run_and_a_resume_continues_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("mlflow")
    from mlflow.tracking import MlflowClient

    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"file:{tmp_path / 'mlruns'}")
    monkeypatch.setenv("MLFLOW_ALLOW_FILE_STORE", "true")  # MLflow 3 deprecates file stores
    directory = tmp_path / ".runs" / "prior-x"
    with _killed_at(3), pytest.raises(_Killed):
        _run(directory, "mlflow")
    _run(directory, "mlflow", resume=True, steps=8)  # a resume may change --steps alone

    client = MlflowClient()
    experiment = client.get_experiment_by_name("didi")
    assert experiment is not None
    (run,) = client.search_runs([experiment.experiment_id])
    assert run.data.tags["didi.run_id"] == _run_id(directory)
    assert run.info.run_name == "prior-x" and run.info.status == "FINISHED"
    assert run.data.params == {k: str(v) for k, v in flat_params(CONFIG).items()}
    assert run.data.params["dim_mults"] == "[1, 2]" and run.data.params["guide"] == "null"
    steps = sorted({m.step for m in client.get_metric_history(run.info.run_id, "loss")})
    assert steps == list(range(1, 9))


def test_flat_params_flattens_and_stringifies() -> None:
    config: dict[str, Any] = {"a": {"b": 1, "c": [2]}, "d": "x", "e": False, "f": 0.5}
    assert flat_params(config) == {"a.b": 1, "a.c": "[2]", "d": "x", "e": "false", "f": 0.5}


def test_a_dashboard_that_fails_is_one_line_and_after_the_publish_a_warning(
    didi: Didi, store: Path, trained: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("tensorboard")
    from didi_cli.train import loggers

    copy_trained(trained, store, ("dataset", "prior", "skills"))

    def no_server(*args: object, **kwargs: object) -> None:
        raise ConnectionError("server at 10.0.0.1 refused")

    with monkeypatch.context() as patch:
        patch.setattr(loggers.TensorBoardLogger, "__init__", no_server)
        out = didi("train-prior", "--dataset", "dataset/push-t-mix", "--name", "nope",
                   *TINY_PRIOR, "--logger", "tensorboard")  # fmt: skip
    assert out.code == 5 and out.stderr.count("error:") == 1
    assert "--logger tensorboard could not start: ConnectionError" in out.stderr.splitlines()[-1]
    assert not (store / ".runs" / "prior-nope").exists()
    with monkeypatch.context() as patch:
        patch.setattr(loggers.TensorBoardLogger, "log", no_server)
        ev = didi("evaluate", "skills/push-t-mix", "--samples", "4", "--episodes", "0",
                  "--logger", "tensorboard", "--json")  # fmt: skip
    assert ev.code == 0 and ev.json()["artifact"] == "evaluation/push-t-mix@v1"
    assert "warning: --logger tensorboard could not log the evaluation" in ev.stderr
