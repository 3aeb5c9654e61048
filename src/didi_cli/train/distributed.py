"""Data-parallel training across processes launched by torchrun (or ``--nproc N``).

Every rank holds the whole model and draws its share of each global batch from its own
random stream; before every optimiser step the gradients are averaged across ranks (an
optimiser step pre-hook, so the objectives do not know they are distributed), which
leaves every rank with the same weights after every step. Rank 0 alone writes: the run
directory, checkpoints, the published artifact, the output. Whatever only rank 0 does
and may fail goes through ``agree``, so every rank then fails alike instead of waiting
forever in the next collective.

Collectives run on gloo for CPU tensors and NCCL for CUDA ones. With one process
(``WORLD_SIZE`` unset or 1) every function here is a no-op or the identity.
"""

from __future__ import annotations

import hashlib
import logging
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, NoReturn, TypeVar

import torch
import torch.distributed as dist
from torch.utils.hooks import RemovableHandle

from didi_cli.errors import DidiError, ExitCode, UsageError, first_line

T = TypeVar("T")


@dataclass(frozen=True)
class World:
    rank: int = 0
    size: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


class Followed(DidiError):
    """On every other rank, the error rank 0 raised (same exit code and line)."""

    def __init__(self, line: str, code: int) -> None:
        super().__init__(line)
        self.code = ExitCode(code)


def _env_int(name: str, default: int) -> int:
    try:
        return int(os.environ.get(name, default))
    except ValueError:
        return default


def launched() -> bool:
    """Whether torchrun started this process as one of several."""
    return _env_int("WORLD_SIZE", 1) > 1


def env_rank() -> int:
    """This process's global rank as torchrun set it (0 when not launched)."""
    return _env_int("RANK", 0) if launched() else 0


def env_local_rank() -> int | None:
    """This process's rank on its node (which GPU it takes), None when not launched."""
    return _env_int("LOCAL_RANK", 0) if launched() else None


def world() -> World:
    """The current process group's shape, or one process when there is none."""
    if not (dist.is_available() and dist.is_initialized()):
        return World()
    return World(dist.get_rank(), dist.get_world_size(), env_local_rank() or 0)


@contextmanager
def joined(device: torch.device) -> Iterator[World]:
    """Joins the process group torchrun's environment describes (RANK, WORLD_SIZE,
    MASTER_ADDR, MASTER_PORT) for the life of the block, once: an inner ``joined`` reuses
    the outer one's group. Not launched: one process, no group."""
    if not launched() or dist.is_initialized():
        yield world()
        return
    if not dist.is_available():
        raise UsageError(
            "this build of torch has no torch.distributed", hint="train with one process"
        )
    # CPU tensors (metrics, objects) always go through gloo; CUDA ones through NCCL
    backend = "cpu:gloo,cuda:nccl" if device.type == "cuda" else "gloo"
    if device.type == "cuda":
        torch.cuda.set_device(device)
    dist.init_process_group(backend=backend)
    try:
        yield world()
        # no rank tears the group down while another still talks through it
        dist.barrier()
    finally:
        dist.destroy_process_group()


def leave(code: int) -> NoReturn:
    """Ends the process with ``code``. A rank of a distributed run, its work done and
    written, leaves at once: libtorch's teardown at interpreter exit now and then aborted
    a finished rank (std::terminate, exit -6), which fails the whole torchrun job."""
    if launched():
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


def agree(fn: Callable[[], T]) -> T:
    """Runs ``fn`` on rank 0 alone; every rank returns its (picklable) result, or raises
    what it raised (``Followed`` on the others, with its exit code)."""
    if world().size == 1:
        return fn()
    box: list[Any] = [None]
    if world().main:
        try:
            value = fn()
        except BaseException as exc:
            if isinstance(exc, DidiError):
                box[0] = ("error", int(exc.code), exc.one_line())
            elif isinstance(exc, KeyboardInterrupt):
                box[0] = ("error", int(ExitCode.INTERRUPTED), "interrupted")
            else:
                what = f"rank 0 failed: {type(exc).__name__}: {first_line(exc)}"
                box[0] = ("error", int(ExitCode.INTERNAL), what)
            dist.broadcast_object_list(box, src=0)
            raise
        box[0] = ("ok", value)
        dist.broadcast_object_list(box, src=0)
        return value
    dist.broadcast_object_list(box, src=0)
    if box[0][0] == "error":
        raise Followed(box[0][2], box[0][1])
    result: T = box[0][1]
    return result


def shard(batch_size: int) -> tuple[int, float]:
    """(rows this rank draws of a global batch of ``batch_size``, its share of the
    gradient and the metrics): the rows split as evenly as they go, weighted by count so
    that uneven shards still average like one batch."""
    w = world()
    if batch_size < w.size:
        raise UsageError(
            f"batch_size {batch_size} is smaller than the {w.size} processes training it",
            hint=f"use --set batch_size=N with N >= {w.size}, or fewer processes",
        )
    rows = batch_size // w.size + (1 if w.rank < batch_size % w.size else 0)
    return rows, rows / batch_size


def average_gradients(optimizer: torch.optim.Optimizer, share: float) -> RemovableHandle:
    """Before every ``optimizer.step()``, replaces each parameter's gradient with the
    share-weighted sum over ranks: the gradient of the mean loss over the global batch.
    A gradient missing on a rank counts as zero there; one missing on every rank stays
    missing (as one process would leave it, so Adam skips that parameter alike)."""

    def hook(opt: torch.optim.Optimizer, args: Any, kwargs: Any) -> None:
        params = [p for group in opt.param_groups for p in group["params"]]
        buckets: dict[tuple[torch.device, torch.dtype], list[torch.Tensor]] = {}
        for p in params:
            buckets.setdefault((p.device, p.dtype), []).append(p)
        for bucket in buckets.values():
            # one collective per bucket: flattened gradients, then one has-gradient flag each
            parts = [
                (p.grad * share if p.grad is not None else torch.zeros_like(p)).reshape(-1)
                for p in bucket
            ]
            flags = torch.tensor(
                [float(p.grad is not None) for p in bucket], dtype=bucket[0].dtype
            ).to(bucket[0].device)
            flat = torch.cat([*parts, flags])
            dist.all_reduce(flat)
            offset = 0
            for p, seen in zip(bucket, flat[-len(bucket) :].tolist(), strict=True):
                summed = flat[offset : offset + p.numel()].view_as(p)
                offset += p.numel()
                if not seen:
                    continue
                if p.grad is None:
                    p.grad = summed.clone()
                else:
                    p.grad.copy_(summed)

    return optimizer.register_step_pre_hook(hook)


def reduce_metrics(
    metrics: dict[str, float], share: float, *, stop: bool = False
) -> tuple[dict[str, float], bool]:
    """(the share-weighted sum of ``metrics`` over ranks, whether any rank asked to
    stop): every rank gets the same numbers, so all of them log, stop or diverge at the
    same step. The names must be the same on every rank."""
    if world().size == 1:
        return metrics, stop
    values = torch.tensor(
        [*(v * share for v in metrics.values()), float(stop)], dtype=torch.float64
    )
    dist.all_reduce(values)
    summed = values.tolist()
    return dict(zip(metrics, summed[:-1], strict=True)), summed[-1] > 0


def all_gather(obj: T) -> list[T]:
    """Every rank's ``obj``, in rank order (picklable objects)."""
    w = world()
    if w.size == 1:
        return [obj]
    out: list[Any] = [None] * w.size
    dist.all_gather_object(out, obj)
    return out


def broadcast_modules(modules: Sequence[torch.nn.Module]) -> None:
    """Copies rank 0's parameters and buffers into every rank's modules, in place."""
    if world().size == 1:
        return
    for module in modules:
        for tensor in module.state_dict().values():
            dist.broadcast(tensor, src=0)


def stream_seed(cpu_state: torch.Tensor, rank: int) -> int:
    """A seed for ``rank``'s random stream, derived from rank 0's generator state: ranks
    that start from the same state draw different windows, and a resumed run with more
    ranks than its checkpoint saved derives the new ones the same way."""
    digest = hashlib.sha256(cpu_state.numpy().tobytes() + rank.to_bytes(4, "little")).digest()
    return int.from_bytes(digest[:8], "little") >> 1


def sample_in_shards(
    draw: Callable[[torch.Tensor], torch.Tensor],
    rows: torch.Tensor,
    *,
    seed: int,
    chunk: int = 1024,
    advance: Callable[[int], None] | None = None,
) -> torch.Tensor:
    """``draw`` applied to ``rows`` in chunks of ``chunk``, the chunks spread over the
    ranks (rank r draws chunks r, r + N, ...) and gathered: (len(rows), ...) on every rank.

    Chunk k is drawn under its own seed (from ``seed`` and k), so the result is the same
    for any number of ranks, one included. ``advance(done)`` is told how many of this
    rank's rows are drawn (times the number of ranks: an estimate of the whole).
    """
    w = world()
    parts = list(rows.split(chunk))
    mine: list[torch.Tensor] = []
    devices = [rows.device] if rows.is_cuda else []
    for k in range(w.rank, len(parts), w.size):
        with torch.random.fork_rng(devices=devices):
            torch.manual_seed(seed * 1_000_003 + k)
            mine.append(draw(parts[k]))
        if advance is not None:
            advance(min(len(rows), sum(len(x) for x in mine) * w.size))
    if w.size == 1:
        return torch.cat(mine)
    if not mine:  # more ranks than chunks: this rank contributes nothing but the shape
        with torch.random.fork_rng(devices=devices):
            mine.append(draw(parts[0][:1])[:0])
    local = torch.cat(mine)
    # all_gather wants equal shapes: pad every rank's chunks to the longest rank's rows
    most = -(-len(parts) // w.size) * chunk
    padded = torch.zeros((most, *local.shape[1:]), dtype=local.dtype, device=local.device)
    padded[: len(local)] = local
    gathered = [torch.empty_like(padded) for _ in range(w.size)]
    dist.all_gather(gathered, padded)
    ordered = []
    for k, part in enumerate(parts):
        owner, slot = k % w.size, k // w.size
        ordered.append(gathered[owner][slot * chunk : slot * chunk + len(part)])
    return torch.cat(ordered)


def per_rank_threads(requested: int | None, free: int) -> int | None:
    """Torch threads for each process: what was asked (per process), else the free CPUs
    shared by the processes on this node (each taking all of them would oversubscribe)."""
    if requested is not None or not launched() or os.environ.get("DIDI_THREADS"):
        return requested
    return max(1, free // max(1, _env_int("LOCAL_WORLD_SIZE", 1)))


def relaunch(nproc: int, refs: dict[str, str], threads: int) -> NoReturn:
    """Runs this command again as ``nproc`` processes on this node through
    ``torch.distributed.run`` (torchrun), without ``--nproc``, and exits with rank 0's
    code. ``refs``: option -> artifact reference, for options given as ``-`` (standard
    input is read here once; the children would race for it)."""
    from torch.distributed import run as torchrun
    from torch.distributed.elastic.multiprocessing.api import SignalException
    from torch.distributed.elastic.multiprocessing.errors import ChildFailedError

    args = _child_args(sys.argv[1:], refs)
    # the children print their own errors; rank 0's exit code is mapped below
    logging.getLogger("torch.distributed.elastic").setLevel(logging.CRITICAL)
    os.environ.setdefault("OMP_NUM_THREADS", str(threads))  # else torchrun warns and sets 1
    launch = ["--standalone", f"--nproc_per_node={nproc}", "-m", "didi_cli", *args]
    try:
        torchrun.run(torchrun.parse_args(launch))
    except ChildFailedError as exc:
        # every rank fails alike (``agree``), but torchrun kills the others as soon as
        # one exits: the code is rank 0's when it exited of itself, else the first's that did
        codes = {rank: f.exitcode for rank, f in sorted(exc.failures.items())}
        exited = [code for rank, code in codes.items() if code > 0 and rank == 0]
        exited += [code for code in codes.values() if code > 0]
        sys.exit(exited[0] if exited else int(ExitCode.INTERRUPTED))
    except SignalException:
        sys.exit(int(ExitCode.INTERRUPTED))
    sys.exit(0)


def _child_args(argv: list[str], refs: dict[str, str]) -> list[str]:
    """``argv`` without ``--nproc N`` (or ``--nproc=N``), each ``-`` of ``refs``' options
    replaced by its reference."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        arg = argv[i]
        if arg == "--nproc":
            i += 2
            continue
        if arg.startswith("--nproc="):
            i += 1
            continue
        name, eq, value = arg.partition("=")
        if eq and value == "-" and name in refs:
            out.append(f"{name}={refs[name]}")
        elif arg in refs and i + 1 < len(argv) and argv[i + 1] == "-":
            out += [arg, refs[arg]]
            i += 1
        else:
            out.append(arg)
        i += 1
    return out
