"""The one training loop: steps, metrics CSV, atomic checkpoints, exact resume.

An objective owns its modules and optimisers and supplies ``step(t) -> metrics`` (t: the
steps already taken, so a schedule resumes where it stopped); the loop
owns everything else. A run lives in ``<store>/.runs/<kind>-<name>/`` until it finishes
and is published as an artifact; killing it at any moment leaves the last checkpoint
(written aside, then renamed) and never touches a published artifact. One process at a
time holds a run (``hold_run``: ``<kind>-<name>.lock`` beside it) from before its first
step until it is published: a second one would delete or overwrite the first's checkpoint,
or the finished run before it is published.
"""

from __future__ import annotations

import csv
import fcntl
import math
import os
import shutil
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import torch
from torch import nn

from didi_cli.errors import DidiError, ExitCode, UsageError
from didi_cli.store import Store

CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.csv"


class Objective(Protocol):
    """What a method gives the loop."""

    def modules(self) -> dict[str, nn.Module]: ...
    def optimizers(self) -> dict[str, torch.optim.Optimizer]: ...
    def step(self, t: int) -> dict[str, float]: ...
    def validate(self) -> dict[str, float]: ...


class Interrupted(DidiError):
    code = ExitCode.INTERRUPTED


@dataclass
class RunResult:
    run_dir: Path
    steps: int
    final: dict[str, float]
    resumed_from: int
    seconds: float
    history: list[tuple[int, str, float]] = field(default_factory=list)


Progress = Callable[[int, int, dict[str, float]], None]


def run_dir(store: Store, kind: str, name: str) -> Path:
    return store.root / ".runs" / f"{kind}-{name}"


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
    progress: Progress | None = None,
) -> RunResult:
    """Runs ``objective`` to ``steps`` total steps, resuming from ``directory`` if asked.

    The caller holds the run (``hold_run(directory)``) around this and the publish.
    """
    ckpt_path = directory / CHECKPOINT
    start = 0
    if ckpt_path.exists() and not (resume or fresh):
        raise UsageError(
            f"an unfinished run is waiting in {directory}",
            hint="add --resume to continue it, or --fresh to discard it and start over",
        )
    if resume:
        if not ckpt_path.exists():
            raise UsageError(f"nothing to resume in {directory}", hint="run without --resume")
        start = _load_checkpoint(objective, ckpt_path, config)
        _truncate_metrics(directory / METRICS, start)
    else:
        shutil.rmtree(directory, ignore_errors=True)
    directory.mkdir(parents=True, exist_ok=True)
    began = time.monotonic()
    final: dict[str, float] = {}
    step = start
    board = _tensorboard(directory / "tensorboard")
    with (directory / METRICS).open("a", newline="") as handle:
        writer = csv.writer(handle)
        if start == 0:
            writer.writerow(["step", "name", "value"])

        def log(values: dict[str, float]) -> None:
            writer.writerows([step, k, f"{v:.6g}"] for k, v in values.items())
            if board is not None:
                for k, v in values.items():
                    board.add_scalar(k, v, step)

        _set_mode(objective, train=True)
        try:
            while step < steps:
                metrics = objective.step(step)
                step += 1
                final.update(metrics)
                if step % log_every == 0 or step == steps:
                    log(metrics)
                if step % val_every == 0 or step == steps:
                    _set_mode(objective, train=False)
                    with torch.no_grad():
                        val = objective.validate()
                    _set_mode(objective, train=True)
                    final.update(val)
                    log(val)
                if step % checkpoint_every == 0 and step < steps:
                    handle.flush()
                    _save_checkpoint(objective, ckpt_path, step, config)
                if progress:
                    progress(step, steps, final)
        except KeyboardInterrupt:
            handle.flush()
            _save_checkpoint(objective, ckpt_path, step, config)
            raise Interrupted(
                f"interrupted at step {step} of {steps}",
                hint="run the same command with --resume to continue",
            ) from None
    if board is not None:
        board.close()
    _set_mode(objective, train=False)
    return RunResult(directory, step, final, start, time.monotonic() - began)


@contextmanager
def hold_run(directory: Path) -> Iterator[None]:
    """Holds the run's lock file: a usage error if another process holds it."""
    directory.parent.mkdir(parents=True, exist_ok=True)
    with directory.with_name(directory.name + ".lock").open("a+") as handle:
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


def _tensorboard(directory: Path) -> Any:
    """A SummaryWriter when tensorboard is installed, else None (CSV is always written)."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(str(directory))


def _save_checkpoint(objective: Objective, path: Path, step: int, config: dict[str, Any]) -> None:
    state = {
        "step": step,
        "config": config,
        "modules": {k: m.state_dict() for k, m in objective.modules().items()},
        "optimizers": {k: o.state_dict() for k, o in objective.optimizers().items()},
        "rng": torch.get_rng_state(),  # training draws all its randomness from torch
    }
    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def _load_checkpoint(objective: Objective, path: Path, config: dict[str, Any]) -> int:
    state = torch.load(path, map_location="cpu", weights_only=True)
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
    """Drops rows logged after the checkpoint, so a resumed curve continues, not repeats."""
    if not path.exists():
        return
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    kept = [rows[0]] + [r for r in rows[1:] if int(r[0]) <= step] if rows else []
    with path.open("w", newline="") as f:
        csv.writer(f).writerows(kept)


def read_metrics(path: Path) -> list[tuple[int, str, float]]:
    with path.open(newline="") as f:
        rows = list(csv.reader(f))[1:]
    return [(int(s), n, float(v)) for s, n, v in rows]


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
            torch.save({k: v.detach().cpu() for k, v in state.items()}, draft.dir / file)
        shutil.copy(result.run_dir / METRICS, draft.dir / METRICS)
        if (result.run_dir / "tensorboard").is_dir():
            shutil.copytree(result.run_dir / "tensorboard", draft.dir / "tensorboard")
        draft.config = config
        draft.parents = parents
        draft.metrics = metrics
        draft.info = {
            "train_seconds": round(result.seconds, 1),
            "resumed_from_step": result.resumed_from,
            **(info or {}),
        }
    shutil.rmtree(result.run_dir, ignore_errors=True)
    return draft.artifact


def load_weights(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, map_location="cpu", weights_only=True)
