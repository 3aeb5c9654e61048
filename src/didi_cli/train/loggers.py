"""Where a run's curves go besides ``metrics.csv``: TensorBoard, Weights & Biases, MLflow.

``metrics.csv`` is always written (the loop owns it, and it is published with the run);
a logger sends the same rows to a dashboard that people watch while the run trains. The
logger is chosen per command (``--logger``), not in the config: it changes nothing in the
run, so a run may be resumed under another one. Each backend is an optional package,
imported only when it is chosen; ``require`` refuses a missing one before anything is
written. Everything a backend keeps locally lives in ``<store>/.logs/`` (outside the run
directory, which is deleted when the run is published):

    tensorboard   events in <store>/.logs/<kind>-<name>/<the run id's first 8 characters>/
                  (a later run of the name is a curve of its own); watch them with
                  tensorboard --logdir <store>/.logs
    wandb         project didi ($WANDB_PROJECT), wandb run id = the didi run id; local
                  files in <store>/.logs/wandb/ (or $WANDB_DIR), WANDB_MODE=offline works
    mlflow        experiment didi ($MLFLOW_EXPERIMENT_NAME) at $MLFLOW_TRACKING_URI, else
                  sqlite:///<store>/.logs/mlflow.db; the run is tagged didi.run_id

A wandb or MLflow run is found again by the didi run's id (``run.json``, recorded in the
published manifest as ``run_id``), so ``--resume`` and ``didi evaluate`` continue it.
"""

from __future__ import annotations

import importlib
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Protocol

from didi_cli.errors import DidiError, NetworkError, UsageError, first_line

if TYPE_CHECKING:
    from didi_cli.store import Artifact, Store

LOGGERS = ("csv", "tensorboard", "wandb", "mlflow")
# what each backend imports; torch's writer is the one that needs the tensorboard package
_MODULES = {"tensorboard": "torch.utils.tensorboard", "wandb": "wandb", "mlflow": "mlflow"}
RUN_TAG = "didi.run_id"  # the MLflow tag that names the didi run
STEP = "step"  # the x-axis of every wandb chart (see WandbLogger)
_MLFLOW_VALUE_LIMIT = 6000  # MLflow refuses longer parameter values

Status = Literal["finished", "stopped", "failed"]


class Logger(Protocol):
    """What the loop sends a dashboard: the run's config once, then metrics by step."""

    def log_hparams(self, config: Mapping[str, Any]) -> None: ...
    def log(self, step: int, metrics: Mapping[str, float]) -> None: ...

    def flush(self) -> None:
        """Everything logged so far is written (the loop calls it before a checkpoint)."""

    def close(self, status: Status = "finished") -> None:
        """``stopped``: interrupted, to be resumed; ``failed``: it diverged."""


class NoLogger:
    """``--logger csv``: the CSV is the loop's own; nothing else to write."""

    def log_hparams(self, config: Mapping[str, Any]) -> None:
        pass

    def log(self, step: int, metrics: Mapping[str, float]) -> None:
        pass

    def flush(self) -> None:
        pass

    def close(self, status: Status = "finished") -> None:
        pass


def logs_dir(store_root: Path) -> Path:
    """``<store>/.logs``: every backend's local files, kept when runs are published."""
    return (
        Path(os.path.abspath(store_root)) / ".logs"
    )  # dashboards beside the store, not a kind of artifact


def tensorboard_dir(store_root: Path, run: str, run_id: str) -> Path:
    """The events of the run with id ``run_id``: a run started again under the same name
    (``--fresh``, or after a publish) gets a directory of its own instead of drawing its
    curve back over the last one's."""
    return logs_dir(store_root) / run / (run_id[:8] or "run")


def require(logger: str) -> None:
    """A usage error for an unknown logger, or one whose package cannot be imported: called
    before a run writes anything, so a missing package leaves nothing half-done."""
    if logger not in LOGGERS:
        raise UsageError(f"unknown logger '{logger}'", hint="use " + " | ".join(LOGGERS))
    if logger == "csv":
        return
    try:
        importlib.import_module(_MODULES[logger])
    except ImportError:
        raise UsageError(
            f"--logger {logger} needs the {logger} package, which is not installed",
            hint=f'pip install "didi-cli[{logger}]"',
        ) from None


def watch_hint(logger: str, store_root: Path) -> str | None:
    """The command that shows the curves, for the CLI to say once (None: nothing to say)."""
    if logger == "tensorboard":
        return f"tensorboard --logdir {logs_dir(store_root)}"
    if logger == "mlflow":
        return f"mlflow ui --backend-store-uri {_mlflow_uri(store_root)}"
    return None


def open_logger(logger: str, *, store_root: Path, run: str, run_id: str, start: int = 0) -> Logger:
    """The logger of the run ``run`` (``<kind>-<name>``) with id ``run_id``; ``start``: the
    step a resumed run continues from (0 for a new run)."""
    require(logger)
    try:  # a dashboard's own failures (no login, no server): one line, before any work
        if logger == "tensorboard":
            return TensorBoardLogger(tensorboard_dir(store_root, run, run_id), start=start)
        if logger == "wandb":
            return WandbLogger(store_root, run, run_id)
        if logger == "mlflow":
            return MlflowLogger(store_root, run, run_id)
    except DidiError:
        raise
    except Exception as exc:
        raise NetworkError(
            f"--logger {logger} could not start: {type(exc).__name__}: {first_line(exc)[:200]}",
            hint=f"check its login or server, or leave --logger {logger} out",
        ) from None
    return NoLogger()


def log_evaluation(
    logger: str, store: Store, skills: Artifact, metrics: Mapping[str, float]
) -> None:
    """Adds an evaluation of ``skills`` to the curves of the run that trained them (the same
    TensorBoard directory, wandb or MLflow run, found by the manifest's ``run_id``), as
    ``eval/<name>`` at the training's last step."""
    if logger == "csv":
        return
    step = int(skills.manifest.metrics.get("steps", 0))  # a planner was not trained: 0
    run_id = str(skills.manifest.info.get("run_id") or "")
    run = f"{skills.manifest.kind}-{skills.manifest.name}"
    # a new TensorBoard writer on the same directory: nothing of the training is purged
    target = open_logger(logger, store_root=store.root, run=run, run_id=run_id)
    try:
        target.log(step, {f"eval/{k}": v for k, v in metrics.items()})
    except Exception as exc:  # the evaluation is published: a dashboard's failure is its own
        raise NetworkError(
            f"--logger {logger} could not log the evaluation: {first_line(exc)[:200]}",
            hint="the evaluation is in the store; log it again later",
        ) from None
    finally:
        target.close()


def flat_params(config: Mapping[str, Any], prefix: str = "") -> dict[str, str | int | float]:
    """A nested config as flat ``a.b`` keys; what is not a number or a string (lists,
    None, booleans) as its JSON text, which dashboards show and filter on as it reads."""
    flat: dict[str, str | int | float] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flat_params(value, f"{name}."))
        elif isinstance(value, int | float | str) and not isinstance(value, bool):
            flat[name] = value
        else:
            flat[name] = json.dumps(value)
    return flat


class TensorBoardLogger:
    """Event files in ``directory``; a resumed run hides the events after its checkpoint
    (logged before a kill, then logged again), so its curves never double back."""

    def __init__(self, directory: Path, *, start: int = 0) -> None:
        from torch.utils.tensorboard import SummaryWriter

        # the loop logs step s after taking it, so the checkpoint of step `start` holds every
        # row up to `start`: only the later ones are replayed
        self._writer = SummaryWriter(str(directory), purge_step=start + 1 if start else None)

    def log_hparams(self, config: Mapping[str, Any]) -> None:
        from torch.utils.tensorboard.summary import hparams

        # the session's start and end, not the experiment summary add_hparams writes: without
        # one, the HParams dashboard lists every scalar of the run as a metric (and add_hparams
        # would also start a second run in a subdirectory)
        _, start, end = hparams(flat_params(config), {})
        events = self._writer.file_writer
        assert events is not None  # made by SummaryWriter(), gone only after close()
        events.add_summary(start)
        events.add_summary(end)

    def log(self, step: int, metrics: Mapping[str, float]) -> None:
        for key, value in metrics.items():
            self._writer.add_scalar(key, value, step)

    def flush(self) -> None:
        self._writer.flush()

    def close(self, status: Status = "finished") -> None:
        self._writer.close()


class WandbLogger:
    """A wandb run whose id is the didi run's, resumed when it exists (``--resume``,
    ``didi evaluate``). Every metric is charted against ``step``, a logged value, rather
    than wandb's own step, which must only grow: evaluation comes after the training's last
    step at that same step, and a resumed run replays the steps after its checkpoint."""

    def __init__(self, store_root: Path, run: str, run_id: str) -> None:
        import wandb

        folder = Path(os.environ.get("WANDB_DIR") or logs_dir(store_root))
        folder.mkdir(parents=True, exist_ok=True)
        self._run = wandb.init(
            project=os.environ.get("WANDB_PROJECT", "didi"),
            name=run,
            id=run_id or None,
            resume="allow",
            dir=str(folder),
            # the CLI's progress bars redraw many times a second: wandb would keep every frame
            settings=wandb.Settings(console="off"),
        )
        self._run.define_metric(STEP)
        self._run.define_metric("*", step_metric=STEP)

    def log_hparams(self, config: Mapping[str, Any]) -> None:
        # a resumed run may change --steps, which wandb refuses without allow_val_change
        self._run.config.update(dict(config), allow_val_change=True)  # type: ignore[no-untyped-call, unused-ignore]

    def log(self, step: int, metrics: Mapping[str, float]) -> None:
        self._run.log({**metrics, STEP: step})

    def flush(self) -> None:
        pass  # wandb sends in the background and keeps what it has not sent on disk

    def close(self, status: Status = "finished") -> None:
        self._run.finish(exit_code={"finished": 0, "stopped": 130, "failed": 1}[status])


def _mlflow_uri(store_root: Path) -> str:
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{logs_dir(store_root)}/mlflow.db"


class MlflowLogger:
    """An MLflow run in experiment ``didi`` (or $MLFLOW_EXPERIMENT_NAME), tagged with the
    didi run's id and found by it again. Through a client, not the ``mlflow.start_run``
    API, so that the library leaves no active run behind in its caller's process."""

    def __init__(self, store_root: Path, run: str, run_id: str) -> None:
        from mlflow.tracking import MlflowClient

        uri = _mlflow_uri(store_root)
        if uri.startswith("sqlite:///"):
            logs_dir(store_root).mkdir(parents=True, exist_ok=True)
        self._client = MlflowClient(tracking_uri=uri)
        name = os.environ.get("MLFLOW_EXPERIMENT_NAME", "didi")
        experiment = self._client.get_experiment_by_name(name)
        experiment_id = (
            experiment.experiment_id
            if experiment is not None
            else self._client.create_experiment(name)
        )
        found = (
            self._client.search_runs(
                [experiment_id], filter_string=f"tags.`{RUN_TAG}` = '{run_id}'", max_results=1
            )
            if run_id
            else []
        )
        if found:
            self.run_id = found[0].info.run_id
            self._client.update_run(self.run_id, status="RUNNING")
        else:
            tags = {RUN_TAG: run_id} if run_id else {}
            self.run_id = self._client.create_run(
                experiment_id, tags=tags, run_name=run
            ).info.run_id

    def log_hparams(self, config: Mapping[str, Any]) -> None:
        from mlflow.entities import Param

        # MLflow refuses to change a logged parameter: a resumed run (where only --steps may
        # differ) keeps its first values, and its metrics show how far it went
        logged = self._client.get_run(self.run_id).data.params
        params = [
            Param(k, str(v)[:_MLFLOW_VALUE_LIMIT])
            for k, v in flat_params(config).items()
            if k not in logged
        ]
        for i in range(0, len(params), 100):  # log_batch takes 100 parameters at a time
            self._client.log_batch(self.run_id, params=params[i : i + 100])

    def log(self, step: int, metrics: Mapping[str, float]) -> None:
        from mlflow.entities import Metric

        now = _now_ms()
        rows = [Metric(k, float(v), now, step) for k, v in metrics.items()]
        self._client.log_batch(self.run_id, metrics=rows)

    def flush(self) -> None:
        pass  # every log_batch is written when it returns

    def close(self, status: Status = "finished") -> None:
        final = {"finished": "FINISHED", "stopped": "KILLED", "failed": "FAILED"}[status]
        self._client.set_terminated(self.run_id, status=final)


def _now_ms() -> int:
    import time

    return int(time.time() * 1000)
