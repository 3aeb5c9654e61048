"""Progress of the long phases (training, the bank of prior samples, fits, rollouts,
imports): the library reports, whoever listens draws. The CLI draws bars on a terminal;
a library user sees nothing unless they call ``listen``.

    with phase("prior samples", total=len(rows), unit="samples") as advance:
        for part in parts:
            ...
            advance(done)                  # absolute count, so a resumed phase starts mid-way
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from contextlib import AbstractContextManager, contextmanager
from typing import Protocol


class Advance(Protocol):
    def __call__(self, done: int, metrics: Mapping[str, float] | None = None) -> None: ...


class Display(Protocol):
    """Opens a bar for one phase; the context manager yields its ``Advance``."""

    def __call__(
        self, description: str, total: int | None, unit: str
    ) -> AbstractContextManager[Advance]: ...


_display: Display | None = None


def listen(display: Display | None) -> Display | None:
    """Routes every phase to ``display`` (None: to nobody); returns the previous one."""
    global _display
    previous, _display = _display, display
    return previous


def _ignore(done: int, metrics: Mapping[str, float] | None = None) -> None:
    pass


@contextmanager
def phase(description: str, total: int | None, *, unit: str = "") -> Iterator[Advance]:
    """A phase of ``total`` units of work (None when unknown)."""
    if _display is None:
        yield _ignore
        return
    with _display(description, total, unit) as advance:
        yield advance


def counted(advance: Advance, every: int = 1) -> Callable[[], None]:
    """A ``tick()`` that advances by one per call, for loops that do not count."""
    done = [0]

    def tick() -> None:
        done[0] += 1
        if done[0] % every == 0:
            advance(done[0])

    return tick
