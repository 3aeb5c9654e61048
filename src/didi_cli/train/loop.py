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
or published: the last good checkpoint stays. A step's metrics may be tensors on the
training device: the loop reads them (a wait for the device) at every step where they live
on the host, and on an accelerator only where it logs, validates, checkpoints or ends, so
the device is never made to wait between those (a divergence is then found at the next of
those steps, still before any checkpoint holds it).

Under torchrun (``didi_cli.train.distributed``) every rank runs this loop on its own
share of each global batch, with the gradients averaged before every optimiser step;
rank 0 alone holds the lock, writes the run directory and checkpoints and publishes,
every rank agrees on where a resumed run starts, and the metrics are averaged over the
ranks before they are logged. The checkpoint holds rank 0's weights and every rank's
random streams, so it resumes with any number of processes.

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
from contextlib import AbstractContextManager, ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import torch
from torch import nn

from didi_cli.config import Precision
from didi_cli.errors import DidiError, ExitCode, StoreError, UsageError
from didi_cli.models.weights import save_torch
from didi_cli.progress import phase
from didi_cli.runtime import keep_threads
from didi_cli.store import Artifact, Store, check_name, writing
from didi_cli.train import distributed
from didi_cli.train.loggers import Logger, NoLogger, Status, open_logger, require

CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.csv"
RUN_FILE = "run.json"


Metrics = dict[str, float | torch.Tensor]  # a step's: numbers, or 0-d tensors not yet read


class Objective(Protocol):
    """What a method gives the loop."""

    def modules(self) -> dict[str, nn.Module]: ...
    def optimizers(self) -> dict[str, torch.optim.Optimizer]: ...
    def step(self, t: int) -> Metrics: ...
    def validate(self) -> dict[str, float]: ...


def metric_values(metrics: Metrics) -> dict[str, float]:
    """The numbers of a step's metrics: one read of the device for all of them."""
    tensors = {k: v for k, v in metrics.items() if isinstance(v, torch.Tensor)}
    read: dict[str, float] = {}
    if tensors:
        stacked = torch.stack([v.detach().float().reshape(()) for v in tensors.values()])
        read = dict(zip(tensors, stacked.tolist(), strict=True))
    return {k: read[k] if k in read else float(v) for k, v in metrics.items()}


def _on_host(metrics: Metrics) -> bool:
    return all(not isinstance(v, torch.Tensor) or v.device.type == "cpu" for v in metrics.values())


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


def _run_facts(directory: Path) -> dict[str, Any]:
    """run.json of a run directory ({} where it cannot be read)."""
    try:
        facts = json.loads((directory / RUN_FILE).read_text())
    except (OSError, ValueError):
        return {}
    return facts if isinstance(facts, dict) else {}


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


def uses_bf16(device: torch.device, precision: Precision) -> bool:
    """ "auto": bf16 on a GPU with bfloat16 units; float32 elsewhere (a CPU without them,
    as most have, runs bf16 slower than float32)."""
    if precision == "auto":
        return device.type == "cuda" and torch.cuda.is_bf16_supported()
    return precision == "bf16"


def autocast(device: torch.device, precision: Precision) -> AbstractContextManager[Any]:
    """The training forward passes' precision: under bf16, matrix products and
    convolutions in bfloat16 and the rest as torch's autocast lists say (on a GPU norms,
    softmaxes and losses in float32); weights, gradients and optimiser state stay float32."""
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=uses_bf16(device, precision))


def compile_forward(module: nn.Module) -> None:
    """Runs ``module``'s forward through ``torch.compile`` (fused kernels, compiled on the
    first calls of each input shape); its weights and state dict stay as they are."""
    module.forward = torch.compile(module.forward)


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
    share: float | None = None,
) -> RunResult:
    """Runs ``objective`` to ``steps`` total steps, resuming from ``directory`` if asked;
    ``logger``: where the metrics go besides the CSV (``didi_cli.train.loggers``).

    The caller holds the run (``hold_run_once(directory)``) around this and the publish.
    Under torchrun every rank calls this with an objective that draws its own rows of each
    global batch; ``share``: their part of the batch (``distributed.shard``; default
    an even split), which weighs its gradients and metrics.
    """
    w = distributed.world()
    share = 1.0 / w.size if share is None else share
    ckpt_path = directory / CHECKPOINT
    opened: list[Logger] = []

    def open_run() -> tuple[int, dict[str, Any] | None, str, int | None]:
        """Rank 0: the checks, the checkpoint, the logger and the run directory."""
        if ckpt_path.exists() and not (resume or fresh):
            raise UsageError(
                f"an unfinished run is waiting in {directory}",
                hint="add --resume to continue it, or --fresh to discard it and start over",
            )
        require(logger)  # a missing package refuses the run before anything is written
        # --resume with no checkpoint (killed before the first one) starts the run afresh:
        # a script that always passes --resume gets the same weights either way
        resuming = resume and ckpt_path.exists()
        state = _read_checkpoint(ckpt_path, config) if resuming else None
        start = int(state["step"]) if state is not None else 0
        run_id = (_run_id(directory) or "") if resuming else uuid.uuid4().hex
        # opened (wandb and MLflow connect) before the run directory changes: a backend
        # that cannot be reached leaves an interrupted run as it was
        store_root = directory.parent.parent  # run_dir: <store>/.runs/<kind>-<name>
        curves = open_logger(
            logger, store_root=store_root, run=directory.name, run_id=run_id, start=start
        )
        try:
            with writing(directory.parent):
                if resuming:
                    _truncate_metrics(directory / METRICS, start)
                else:
                    remove_run(directory)
                    directory.mkdir(parents=True, exist_ok=True)
                    facts = {"run_id": run_id, "threads": torch.get_num_threads()}
                    _write_atomic(directory / RUN_FILE, json.dumps(facts) + "\n")
            curves.log_hparams(config)
        except BaseException:
            curves.close("failed")
            raise
        opened.append(curves)
        threads = _run_facts(directory).get("threads") if resuming else None
        return start, state, run_id, threads if isinstance(threads, int) else None

    # the other ranks get the checkpoint from rank 0: no file system need be shared
    start, state, run_id, threads = distributed.agree(open_run)
    keep_threads(threads)
    if state is not None:
        _apply_checkpoint(objective, state, w.rank)
    elif w.size > 1:
        # the same initial weights everywhere, and a stream of its own for every rank
        distributed.broadcast_modules(list(objective.modules().values()))
        if not w.main:
            torch.manual_seed(distributed.stream_seed(torch.get_rng_state(), w.rank))
    curves: Logger = opened[0] if opened else NoLogger()
    hooks = (
        [distributed.average_gradients(o, share) for o in objective.optimizers().values()]
        if w.size > 1
        else []
    )
    status: Status = "failed"
    try:
        result = _steps(
            objective, directory, config, curves, start=start, steps=steps,
            checkpoint_every=checkpoint_every, val_every=val_every, log_every=log_every,
            description=description, share=share,
        )  # fmt: skip
        status = "finished"
    except Interrupted:
        status = "stopped"
        raise
    finally:
        for hook in hooks:
            hook.remove()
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
    share: float,
) -> RunResult:
    """Steps ``start`` to ``steps``: metrics to the CSV and ``curves``, checkpoints."""
    w = distributed.world()
    ckpt_path = directory / CHECKPOINT
    began = time.monotonic()
    final: dict[str, float] = {}
    step = start
    with ExitStack() as files:
        handle: Any = None
        if w.main:  # the other ranks write nothing
            files.enter_context(writing(directory.parent))
            handle = files.enter_context((directory / METRICS).open("a", newline=""))
            writer = csv.writer(handle)
            if start == 0:
                writer.writerow(["step", "name", "value"])

        def log(values: dict[str, float]) -> None:
            if handle is not None:
                writer.writerows([step, k, f"{v:.6g}"] for k, v in values.items())
                curves.log(step, values)

        def save() -> None:
            streams = distributed.all_gather(_rng_state())

            def write() -> None:
                # every row logged up to this step is written before the checkpoint that
                # holds it
                handle.flush()
                curves.flush()
                _save_checkpoint(objective, ckpt_path, step, config, streams)

            distributed.agree(write)

        _set_mode(objective, train=True)
        stopped = False
        try:
            with (
                _stop_requests(repeats_stop=w.size == 1) as asked,
                phase(description, steps, unit="steps") as advance,
            ):
                while step < steps:
                    if asked and w.size == 1:
                        stopped = True
                        break
                    pending = objective.step(step)
                    step += 1
                    logged = step % log_every == 0 or step == steps
                    validated = step % val_every == 0 or step == steps
                    saved = step % checkpoint_every == 0 and step < steps
                    stop = False
                    if logged or validated or saved or _on_host(pending):
                        # the ranks stop together: at the step where any of them was asked
                        metrics, stop = distributed.reduce_metrics(
                            metric_values(pending), share, stop=bool(asked)
                        )
                        _check_finite(metrics, step, ckpt_path, handle)
                        final.update(metrics)
                        if logged:
                            log(metrics)
                    if validated:
                        _set_mode(objective, train=False)
                        with torch.no_grad():
                            val = objective.validate()
                        _set_mode(objective, train=True)
                        val, _ = distributed.reduce_metrics(val, 1.0 / w.size)
                        _check_finite(val, step, ckpt_path, handle)
                        final.update(val)
                        log(val)
                    if saved:
                        save()
                    advance(step, final)
                    if stop and w.size > 1 and step < steps:
                        stopped = True
                        break
            if stopped:  # SIGINT or SIGTERM: stopped between two steps
                raise KeyboardInterrupt
        except KeyboardInterrupt:
            # several ranks can only write a checkpoint they all stopped for
            if w.size == 1 or stopped:
                save()
            raise Interrupted(
                f"interrupted at step {step} of {steps}",
                hint="run the same command with --resume to continue",
            ) from None
    _set_mode(objective, train=False)
    return RunResult(directory, step, final, start, time.monotonic() - began)


@contextmanager
def _stop_requests(*, repeats_stop: bool = True) -> Iterator[list[int]]:
    """SIGINT (Ctrl-C) and SIGTERM (what ``kill``, ``scancel`` and preemption send) ask the
    loop to stop at the next step boundary, so the checkpoint it writes holds whole steps
    only; a second one stops at once unless ``repeats_stop`` is off (under torchrun, which
    passes on to every rank the Ctrl-C the terminal already sent it, and kills the ranks
    itself when they take too long). Outside the main thread signals cannot be caught and
    Ctrl-C interrupts as usual."""
    asked: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield asked
        return

    def ask(signum: int, frame: object) -> None:
        if asked and repeats_stop:  # asked twice: stop now, in the middle of the step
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
    if handle is not None:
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


@contextmanager
def hold_run_once(directory: Path) -> Iterator[None]:
    """``hold_run`` for every rank of a run: rank 0 takes the lock, the others wait for it
    (and fail as it fails)."""
    with ExitStack() as stack:
        distributed.agree(lambda: stack.enter_context(hold_run(directory)))
        yield


def published_already(
    store: Store, kind: str, name: str, directory: Path, *, resume: bool
) -> Artifact | None:
    """Inside the held run: the artifact to return instead of training, for a run asked
    to resume that was published before its directory was removed. A published run's
    leftover directory is removed either way (agreed across ranks)."""

    def check() -> Artifact | None:
        done = finished_run(store, kind, name, directory)
        if done is None:
            return None
        remove_run(directory)
        return done if resume else None

    return distributed.agree(check)


def _set_mode(objective: Objective, *, train: bool) -> None:
    for module in objective.modules().values():
        module.train(train)


def _rng_state() -> dict[str, Any]:
    """This process's generators: the CPU's and every visible GPU's (the batches and the
    noise are drawn on the training device)."""
    state: dict[str, Any] = {"cpu": torch.get_rng_state(), "cuda": []}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    if torch.backends.mps.is_available():
        state["mps"] = torch.mps.get_rng_state()
    return state


def _set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["cpu"])
    if torch.cuda.is_available():
        # applied when CUDA starts, if it has not yet; GPUs no longer visible are skipped
        for index, cuda in enumerate(state.get("cuda", [])[: torch.cuda.device_count()]):
            torch.cuda.set_rng_state(cuda, index)
    if "mps" in state and torch.backends.mps.is_available():
        torch.mps.set_rng_state(state["mps"])


def _save_checkpoint(
    objective: Objective,
    path: Path,
    step: int,
    config: dict[str, Any],
    streams: list[dict[str, Any]],
) -> None:
    """``streams``: every rank's generators, rank 0's first."""
    state = {
        "step": step,
        "config": config,
        "modules": {k: m.state_dict() for k, m in objective.modules().items()},
        "optimizers": {k: o.state_dict() for k, o in objective.optimizers().items()},
        "rng": streams[0]["cpu"],  # training draws all its randomness from torch
        "cuda_rng": streams[0]["cuda"],
        "rng_ranks": streams,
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


def _read_checkpoint(path: Path, config: dict[str, Any]) -> dict[str, Any]:
    """The checkpoint's contents, refused when damaged or made with another config."""
    try:
        state: dict[str, Any] = torch.load(path, map_location="cpu", weights_only=True)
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
    return state


def _apply_checkpoint(objective: Objective, state: dict[str, Any], rank: int) -> None:
    """Loads the weights and optimisers, and ``rank``'s random streams: the one it saved,
    or, resumed with more ranks than saved any, one derived from rank 0's."""
    for k, module in objective.modules().items():
        module.load_state_dict(state["modules"][k])
    for k, opt in objective.optimizers().items():
        opt.load_state_dict(state["optimizers"][k])
    # checkpoints before several ranks held rank 0's CPU stream (and CUDA's) alone
    streams = state.get("rng_ranks") or [{"cpu": state["rng"], "cuda": state.get("cuda_rng", [])}]
    if rank < len(streams):
        _set_rng_state(streams[rank])
    else:
        torch.manual_seed(distributed.stream_seed(state["rng"], rank))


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
    """``cpu``, ``cuda`` (under torchrun: the GPU of this rank's LOCAL_RANK), ``cuda:N``,
    ``mps`` or ``auto`` (CUDA when there is a GPU, else the CPU), checked to exist."""
    local = distributed.env_local_rank()
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    kind, colon, index = device.partition(":")
    if kind == "cuda" and (not colon or index.isdigit()):
        if not torch.cuda.is_available():
            raise UsageError(
                f"--device {device}, but no CUDA device is available",
                hint="use --device cpu or auto",
            )
        if index and local is not None:
            raise UsageError(
                f"--device {device} under torchrun: each process takes the GPU of its LOCAL_RANK",
                hint="pass --device cuda (or auto), and CUDA_VISIBLE_DEVICES to choose GPUs",
            )
        # TF32 matmuls and convolutions where the GPU has them (torch leaves matmuls off)
        torch.set_float32_matmul_precision("high")
        torch.backends.cudnn.allow_tf32 = True
        chosen = int(index) if index else local
        if chosen is None:
            return torch.device("cuda")
        count = torch.cuda.device_count()
        if chosen >= count:
            noun = "device is" if count == 1 else "devices are"
            raise UsageError(
                f"--device cuda:{chosen}, but {count} CUDA {noun} visible",
                hint=f"use cuda:0 to cuda:{count - 1}, or fewer processes per node",
            )
        return torch.device("cuda", chosen)
    if device == "mps":
        if not torch.backends.mps.is_available():
            raise UsageError(
                "--device mps, but MPS is not available (it needs Apple silicon and a torch"
                " built for it)",
                hint="use --device cpu or auto",
            )
        return torch.device("mps")
    if device == "cpu":
        return torch.device("cpu")
    raise UsageError(f"unknown device '{device}'", hint="use cpu, cuda, cuda:N, mps or auto")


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
    """Publishes the finished run as ``kind/name``: state dicts, metrics CSV, manifest
    (rank 0 alone; every rank returns the artifact)."""

    def write() -> Any:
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
        facts = json.dumps({"run_id": result.run_id}) + "\n"
        _write_atomic(_last_run_file(result.run_dir), facts)
        remove_run(result.run_dir)
        return draft.artifact

    return distributed.agree(write)
