"""Errors a user can act on. Each carries an exit code and a one-line fix."""

from __future__ import annotations

from enum import IntEnum


class ExitCode(IntEnum):
    """Process exit codes; documented in the README."""

    OK = 0
    INTERNAL = 1  # a bug in didi: rerun with --debug and report it
    USAGE = 2  # bad option, unknown config key, unknown dataset name (also typer's own)
    DATA = 3  # input data missing, unreadable, truncated, or inconsistent
    INTEGRITY = 4  # checksum mismatch
    NETWORK = 5  # the network or a host cannot be reached
    STORE = 6  # an artifact that was asked for does not exist or is damaged
    INTERRUPTED = 130


class DidiError(Exception):
    """An error with a message that names the problem and a hint that names the fix."""

    code: ExitCode = ExitCode.INTERNAL

    def __init__(self, message: str, *, hint: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.hint = hint

    def one_line(self) -> str:
        text = self.message.rstrip(".")
        return f"{text}: {self.hint}" if self.hint else text

    def __str__(self) -> str:
        return self.one_line()


class UsageError(DidiError):
    code = ExitCode.USAGE


class DataError(DidiError):
    code = ExitCode.DATA


class IntegrityError(DidiError):
    code = ExitCode.INTEGRITY


class NetworkError(DidiError):
    code = ExitCode.NETWORK


class StoreError(DidiError):
    code = ExitCode.STORE


def first_line(exc: BaseException) -> str:
    """The first line of an exception's message, or its type's name when it has none."""
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


class StateResetError(UsageError):
    """An env that does not start where ``reset(options={"state": ...})`` asked: rollouts
    from given start states would silently start from its own random ones."""
