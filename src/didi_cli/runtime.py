"""How much of the machine a command uses: torch's thread count, chosen once per process."""

from __future__ import annotations

import os

from didi_cli.errors import UsageError

THREADS_ENV = "DIDI_THREADS"


def available_cpus() -> int:
    """CPUs this process may run on (a container's or a job's share, not the host's)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def thread_choice(requested: int | None) -> tuple[int, str]:
    """(threads, why): ``--threads``, else ``DIDI_THREADS``, else the CPUs nobody else is
    using now (the available ones less the one-minute load average, at least one).

    Torch's own default (every core) is the worst choice on a shared machine, where its
    waiting workers spin on busy cores; on an idle one every core pays for training
    (results/runtime.md measures both with benchmarks/threads.py).
    """
    why = "--threads"
    if requested is None and os.environ.get(THREADS_ENV):
        raw, why = os.environ[THREADS_ENV], THREADS_ENV
        try:
            requested = int(raw)
        except ValueError:
            raise UsageError(
                f"{THREADS_ENV}={raw!r} is not a whole number",
                hint=f"set {THREADS_ENV}=1 (or unset it)",
            ) from None
    if requested is not None:
        if requested < 1:
            raise UsageError(f"{why} must be at least 1, not {requested}", hint="pass 1 or more")
        return requested, why
    cpus = available_cpus()
    try:
        busy = os.getloadavg()[0]
    except OSError:
        busy = 0.0
    threads = max(1, min(cpus, round(cpus - busy)))
    return threads, f"{cpus} CPUs less a load of {busy:.1f}"


_pinned: list[bool] = [False]  # --threads or DIDI_THREADS chose the count, not the load


def set_threads(requested: int | None) -> int:
    """Sets torch's intra-op threads for this process; returns the count chosen."""
    import torch

    threads, why = thread_choice(requested)
    _pinned[0] = why in ("--threads", THREADS_ENV)
    torch.set_num_threads(threads)
    return threads


def keep_threads(count: int | None) -> None:
    """A resumed run takes the thread count it started with, unless one was asked for:
    torch's reductions split differently over another count, and the resumed weights
    would no longer equal an uninterrupted run's."""
    import torch

    if count is not None and count > 0 and not _pinned[0] and count != torch.get_num_threads():
        torch.set_num_threads(count)
