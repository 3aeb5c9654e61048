"""The one training loop: steps, metrics CSV, atomic checkpoints, exact resume.

An objective owns its modules and optimisers and supplies ``step(t) -> metrics`` (t: the
steps already taken, so a schedule resumes where it stopped); the loop
owns everything else. A run lives in ``<store>/.runs/<kind>-<name>/`` until it finishes
and is published as an artifact; killing it at any moment leaves the last checkpoint
(written aside, then renamed) and never touches a published artifact. One process at a
time holds a run (``hold_run``: ``.<kind>-<name>.lock`` beside it) from before its first
step until it is published: a second one would delete or overwrite the first's checkpoint,
or the finished run before it is published. Each run has an id (``run.json``) that its
published manifest records and that stays beside the run directory once it is published
(``.<kind>-<name>.published``), so a run killed after its publish, before or while its
directory is removed, is recognised as finished instead of being published twice:
``--resume`` of a run that was published returns its artifact.

A step whose metrics are NaN or infinite stops the run before anything is checkpointed
or published: the last good checkpoint stays.

Besides the CSV, a logger (``didi_cli.train.loggers``: TensorBoard, wandb, MLflow) may get
the same metrics; it is not part of the run's config, and its files live outside the run
directory, so they outlive the publish.
"""

from __future__ import annotations

import csv
import fcntl
import json
import math
import os
import shutil
import signal
import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import torch
from torch import nn

from didi_cli.errors import DidiError, ExitCode, StoreError, UsageError
from didi_cli.models.weights import save_torch
from didi_cli.progress import phase
from didi_cli.store import Artifact, Store, check_name, writing
from didi_cli.train.loggers import Logger, Status, open_logger, require

CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.csv"
RUN_FILE = "run.json"


class Objective(Protocol):
    """What a method gives the loop."""

    def modules(self) -> dict[str, nn.Module]: ...
    def optimizers(self) -> dict[str, torch.optim.Optimizer]: ...
    def step(self, t: int) -> dict[str, float]: ...
    def validate(self) -> dict[str, float]: ...


class Interrupted(DidiError):
    code = ExitCode.INTERRUPTED


class Diverged(UsageError):
    """A loss or metric became NaN or infinite: almost always a setting (the learning rate)."""


@dataclass
class RunResult:
    run_dir: Path
    steps: int
    final: dict[str, float]
    resumed_from: int
    seconds: float
    run_id: str = ""
    history: list[tuple[int, str, float]] = field(default_factory=list)


def run_dir(store: Store, kind: str, name: str) -> Path:
    """Where the run that will publish ``kind/name`` keeps its checkpoint and metrics."""
    return store.inside(".runs", f"{check_name(kind, 'kind')}-{check_name(name)}")


def remove_run(directory: Path) -> None:
    """Removes a run directory: renamed aside first, then deleted (a deletion a kill cut
    short is finished by the next removal)."""
    aside = directory.with_name(f".{directory.name}.removing")
    shutil.rmtree(aside, ignore_errors=True)
    if directory.exists():
        directory.rename(aside)
    shutil.rmtree(aside, ignore_errors=True)


def _last_run_file(directory: Path) -> Path:
    return directory.with_name(f".{directory.name}.published")


def finished_run(store: Store, kind: str, name: str, directory: Path) -> Artifact | None:
    """The published version of the run in ``directory`` when it was published already:
    a process killed after its publish, before or while its run directory was removed.
    With no run directory, the run last published under this name (its id is recorded
    beside the run directory before the directory goes)."""
    run_id = _run_id(directory) if directory.exists() else _run_id(_last_run_file(directory))
    if run_id is None:
        return None
    for version in reversed(store.versions(kind, name)):
        try:
            artifact = store.resolve(f"{kind}/{name}@v{version}")
        except StoreError:
            continue
        if artifact.manifest.info.get("run_id") == run_id:
            return artifact
    return None


def _run_id(path: Path) -> str | None:
    """The id in a run directory's run.json, or in the file ``path`` itself."""
    try:
        file = path / RUN_FILE if path.is_dir() else path
        value = json.loads(file.read_text()).get("run_id")
    except (OSError, ValueError, AttributeError):
        return None
    return str(value) if value else None


def set_learning_rate(
    optimizer: torch.optim.Optimizer, base: float, schedule: str, t: int, steps: int
) -> None:
    """Sets the rate for step t (0-based) of ``steps``: ``base`` throughout ("constant"), or
    falling from ``base`` to 0 along half a cosine ("cosine"). It depends on t and steps
    alone, so a resumed run continues the schedule (one resumed with more steps stretches
    it from there)."""
    rate = base if schedule == "constant" else base * 0.5 * (1 + math.cos(math.pi * t / steps))
    for group in optimizer.param_groups:
        group["lr"] = rate


def seed_everything(seed: int) -> None:
    """Seeds torch, the only source of randomness in training (so resume restores it all)."""
    torch.manual_seed(seed)


def train(
    objective: Objective,
    *,
    directory: Path,
    config: dict[str, Any],
    steps: int,
    checkpoint_every: int,
    val_every: int,
    resume: bool,
    fresh: bool,
    log_every: int = 25,
    description: str = "training",
    logger: str = "csv",
) -> RunResult:
    """Runs ``objective`` to ``steps`` total steps, resuming from ``directory`` if asked;
    ``logger``: where the metrics go besides the CSV (``didi_cli.train.loggers``).

    The caller holds the run (``hold_run(directory)``) around this and the publish.
    """
    ckpt_path = directory / CHECKPOINT
    start = 0
    if ckpt_path.exists() and not (resume or fresh):
        raise UsageError(
            f"an unfinished run is waiting in {directory}",
            hint="add --resume to continue it, or --fresh to discard it and start over",
        )
    require(logger)  # a missing package refuses the run before anything is written
    # --resume with no checkpoint (killed before the first one) starts the run afresh:
    # a script that always passes --resume gets the same weights either way
    resuming = resume and ckpt_path.exists()
    if resuming:
        start = _load_checkpoint(objective, ckpt_path, config)
        run_id = _run_id(directory) or ""
    else:
        run_id = uuid.uuid4().hex
    # opened (wandb and MLflow connect) before the run directory changes: a backend that
    # cannot be reached leaves an interrupted run as it was
    store_root = directory.parent.parent  # run_dir: <store>/.runs/<kind>-<name>
    curves = open_logger(
        logger, store_root=store_root, run=directory.name, run_id=run_id, start=start
    )
    status: Status = "failed"
    try:
        with writing(directory.parent):
            if resuming:
                _truncate_metrics(directory / METRICS, start)
            else:
                remove_run(directory)
                directory.mkdir(parents=True, exist_ok=True)
                _write_atomic(directory / RUN_FILE, json.dumps({"run_id": run_id}) + "\n")
        curves.log_hparams(config)
        result = _steps(
            objective, directory, config, curves, start=start, steps=steps,
            checkpoint_every=checkpoint_every, val_every=val_every, log_every=log_every,
            description=description,
        )  # fmt: skip
        status = "finished"
    except Interrupted:
        status = "stopped"
        raise
    finally:
        curves.close(status)
    result.run_id = run_id
    return result


def _steps(
    objective: Objective,
    directory: Path,
    config: dict[str, Any],
    curves: Logger,
    *,
    start: int,
    steps: int,
    checkpoint_every: int,
    val_every: int,
    log_every: int,
    description: str,
) -> RunResult:
    """Steps ``start`` to ``steps``: metrics to the CSV and ``curves``, checkpoints."""
    ckpt_path = directory / CHECKPOINT
    began = time.monotonic()
    final: dict[str, float] = {}
    step = start
    with writing(directory.parent), (directory / METRICS).open("a", newline="") as handle:
        writer = csv.writer(handle)
        if start == 0:
            writer.writerow(["step", "name", "value"])

        def log(values: dict[str, float]) -> None:
            writer.writerows([step, k, f"{v:.6g}"] for k, v in values.items())
            curves.log(step, values)

        def save() -> None:
            # every row logged up to this step is written before the checkpoint that holds it
            handle.flush()
            curves.flush()
            _save_checkpoint(objective, ckpt_path, step, config)

        _set_mode(objective, train=True)
        try:
            with _stop_requests() as asked, phase(description, steps, unit="steps") as advance:
                while step < steps and not asked:
                    metrics = objective.step(step)
                    _check_finite(metrics, step + 1, ckpt_path, handle)
                    step += 1
                    final.update(metrics)
                    if step % log_every == 0 or step == steps:
                        log(metrics)
                    if step % val_every == 0 or step == steps:
                        _set_mode(objective, train=False)
                        with torch.no_grad():
                            val = objective.validate()
                        _set_mode(objective, train=True)
                        _check_finite(val, step, ckpt_path, handle)
                        final.update(val)
                        log(val)
                    if step % checkpoint_every == 0 and step < steps:
                        save()
                    advance(step, final)
            if asked:  # SIGINT or SIGTERM: stopped between two steps
                raise KeyboardInterrupt
        except KeyboardInterrupt:
            save()
            raise Interrupted(
                f"interrupted at step {step} of {steps}",
                hint="run the same command with --resume to continue",
            ) from None
    _set_mode(objective, train=False)
    return RunResult(directory, step, final, start, time.monotonic() - began)


@contextmanager
def _stop_requests() -> Iterator[list[int]]:
    """SIGINT (Ctrl-C) and SIGTERM (what ``kill``, ``scancel`` and preemption send) ask the
    loop to stop at the next step boundary, so the checkpoint it writes holds whole steps
    only; a second one stops at once. Outside the main thread signals cannot be caught and
    Ctrl-C interrupts as usual."""
    asked: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield asked
        return

    def ask(signum: int, frame: object) -> None:
        if asked:  # asked twice: stop now, in the middle of the step
            raise KeyboardInterrupt
        asked.append(signum)

    previous = {sig: signal.signal(sig, ask) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield asked
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _check_finite(metrics: dict[str, float], step: int, ckpt_path: Path, handle: Any) -> None:
    bad = next((k for k, v in metrics.items() if not math.isfinite(v)), None)
    if bad is None:
        return
    handle.flush()
    kept = (
        f"the checkpoint of step {_checkpoint_step(ckpt_path)} is kept"
        if ckpt_path.exists()
        else "nothing was checkpointed"
    )
    raise Diverged(
        f"training diverged at step {step}: {bad} is {metrics[bad]}; nothing was published "
        f"and {kept}",
        hint="lower learning_rate (or check the data for extreme values) and run again "
        "with --fresh",
    )


def _checkpoint_step(path: Path) -> int:
    try:
        return int(torch.load(path, map_location="cpu", weights_only=True)["step"])
    except Exception:  # only for the message: a damaged checkpoint says so on --resume
        return -1


def lock_file(directory: Path) -> Path:
    """The run's lock: beside its directory, named so that no artifact name can clash."""
    return directory.with_name(f".{directory.name}.lock")


@contextmanager
def hold_run(directory: Path) -> Iterator[None]:
    """Holds the run's lock file: a usage error if another process holds it."""
    with writing(directory.parent):
        directory.parent.mkdir(parents=True, exist_ok=True)
        handle = lock_file(directory).open("a+")
    with handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip()
            raise UsageError(
                f"another didi process{f' (pid {holder})' if holder else ''} is training"
                f" the run in {directory}",
                hint="wait for it to finish or stop it, or train under another --name",
            ) from None
        handle.truncate(0)
        handle.write(str(os.getpid()))
        handle.flush()
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _set_mode(objective: Objective, *, train: bool) -> None:
    for module in objective.modules().values():
        module.train(train)


def _save_checkpoint(objective: Objective, path: Path, step: int, config: dict[str, Any]) -> None:
    state = {
        "step": step,
        "config": config,
        "modules": {k: m.state_dict() for k, m in objective.modules().items()},
        "optimizers": {k: o.state_dict() for k, o in objective.optimizers().items()},
        "rng": torch.get_rng_state(),  # training draws all its randomness from torch
    }
    tmp = path.with_suffix(".tmp")
    with writing(path.parent):
        try:
            save_torch(state, tmp)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        os.replace(tmp, path)


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _load_checkpoint(objective: Objective, path: Path, config: dict[str, Any]) -> int:
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
        state["step"], state["config"], state["modules"], state["optimizers"], state["rng"]
    except Exception as exc:  # torch raises many types for a cut or foreign file
        raise StoreError(
            f"the checkpoint {path} is damaged ({type(exc).__name__})",
            hint="run again with --fresh to start over",
        ) from None
    saved = {k: v for k, v in state["config"].items() if k != "steps"}
    wanted = {k: v for k, v in config.items() if k != "steps"}
    if saved != wanted:
        changed = sorted(k for k in set(saved) | set(wanted) if saved.get(k) != wanted.get(k))
        raise UsageError(
            f"--resume with a different config (changed: {', '.join(changed)})",
            hint="resume with the original settings (only --steps may change), or use --fresh",
        )
    for k, module in objective.modules().items():
        module.load_state_dict(state["modules"][k])
    for k, opt in objective.optimizers().items():
        opt.load_state_dict(state["optimizers"][k])
    torch.set_rng_state(state["rng"])
    return int(state["step"])


def _truncate_metrics(path: Path, step: int) -> None:
    """Keeps the rows logged up to the checkpoint's step, so a resumed curve continues, not
    repeats. Every such row was flushed before the checkpoint was written; a row after it
    may have been cut by a kill (a line without its end), and goes with the rest."""
    if not path.exists():
        return
    kept = ["step,name,value\r\n"]
    with path.open(newline="") as f:
        for line in f:
            row = _metric_row(line)
            if row is not None and row[0] <= step:
                kept.append(line)
    _write_atomic(path, "".join(kept))


def _metric_row(line: str) -> tuple[int, str, float] | None:
    """One complete ``step,name,value`` line of the metrics CSV, else None."""
    if not line.endswith("\n"):
        return None  # cut by a kill in the middle of a write
    fields = next(csv.reader([line]), [])
    if len(fields) != 3:
        return None
    try:
        return int(fields[0]), fields[1], float(fields[2])
    except ValueError:
        return None  # the header, or a damaged row


def read_metrics(path: Path) -> list[tuple[int, str, float]]:
    """The (step, name, value) rows of a metrics CSV; a row cut by a kill is skipped."""
    with path.open(newline="") as f:
        return [row for line in f if (row := _metric_row(line)) is not None]


def resolve_device(device: str) -> torch.device:
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device == "cuda" and not torch.cuda.is_available():
        raise UsageError(
            "--device cuda, but no CUDA device is available", hint="use --device cpu or auto"
        )
    if device not in ("cpu", "cuda"):
        raise UsageError(f"unknown device '{device}'", hint="use cpu, cuda or auto")
    return torch.device(device)


def publish(
    store: Store,
    kind: str,
    name: str,
    result: RunResult,
    *,
    weights: dict[str, dict[str, torch.Tensor]],
    config: dict[str, Any],
    parents: list[Any],
    metrics: dict[str, float],
    info: dict[str, Any] | None = None,
) -> Any:
    """Publishes the finished run as ``kind/name``: state dicts, metrics CSV, manifest."""
    with store.draft(kind, name) as draft:
        for file, state in weights.items():
            save_torch({k: v.detach().cpu() for k, v in state.items()}, draft.dir / file)
        shutil.copy(result.run_dir / METRICS, draft.dir / METRICS)
        draft.config = config
        draft.parents = parents
        draft.metrics = metrics
        draft.info = {
            "train_seconds": round(result.seconds, 1),
            "resumed_from_step": result.resumed_from,
            "run_id": result.run_id,
            **(info or {}),
        }
    _write_atomic(_last_run_file(result.run_dir), json.dumps({"run_id": result.run_id}) + "\n")
    remove_run(result.run_dir)
    return draft.artifact
