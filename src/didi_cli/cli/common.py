"""What every command shares: options, output (one JSON object or tables), progress."""

from __future__ import annotations

import contextlib
import json
import os
import sys
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer
from pydantic import BaseModel
from rich.console import Console
from rich.progress import (
    BarColumn,
    DownloadColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    Task,
    TextColumn,
    TimeRemainingColumn,
)
from rich.table import Column
from rich.text import Text

from didi_cli import progress
from didi_cli.errors import StoreError, UsageError
from didi_cli.progress import Advance
from didi_cli.store import Artifact, Store, default_root

StoreOpt = Annotated[
    Path | None,
    typer.Option(
        "--store",
        help="Artifact store root (default: ./artifacts).",
        envvar="DIDI_STORE",
        show_envvar=True,
    ),
]
JsonOpt = Annotated[
    bool,
    typer.Option("--json", help="Print exactly one JSON object on stdout (logs go to stderr)."),
]
# an option that overrides a config key shows the config's default (tests/cli checks it)
SeedOpt = Annotated[int | None, typer.Option("--seed", help="Random seed (default: 0).")]
ConfigOpt = Annotated[
    Path | None,
    typer.Option(
        "--config",
        help="TOML file of config values, or a shipped config's name (locomotion); --set wins.",
    ),
]
SetOpt = Annotated[
    list[str] | None, typer.Option("--set", help="Override a config value: key=value (repeatable).")
]

DeviceOpt = Annotated[
    str, typer.Option("--device", help="cpu | cuda | cuda:N | mps | auto (default: auto).")
]
ThreadsOpt = Annotated[
    int | None,
    typer.Option(
        "--threads",
        help="CPU threads for torch (default: the CPUs not busy now).",
        envvar="DIDI_THREADS",
        show_envvar=True,
    ),
]
ResumeOpt = Annotated[
    bool, typer.Option("--resume", help="Continue the interrupted run of this name.")
]
FreshOpt = Annotated[
    bool, typer.Option("--fresh", help="Discard an interrupted run and start over.")
]
NameOpt = Annotated[
    str | None, typer.Option("--name", help="Artifact name (default: the input's name).")
]


def show_config_option(model: Callable[[], type[BaseModel]]) -> Any:
    """``--show-config``: prints every key of the command's config with its default and a
    line of help, as ``--config`` reads it, and exits (``model`` is imported only then)."""

    def show(value: bool) -> None:
        if value:
            from didi_cli.config import as_toml

            typer.echo(as_toml(model()), nl=False)
            raise typer.Exit()

    return typer.Option(
        "--show-config",
        is_eager=True,
        callback=show,
        help="Print every config key with its default and help (TOML, as --config reads it).",
    )


stderr = Console(stderr=True, highlight=False)
stdout = Console(highlight=False)


def open_store(root: Path | None, refs: Sequence[str] = ()) -> Store:
    """The store of --store, else DIDI_STORE, else ./artifacts; the last is named on stderr
    (nobody chose it), so that a user finds what was written. A command that reads a
    reference from a pipe (``-`` in ``refs``) waits for it first: in a pipeline the line
    then follows the previous stage's bar instead of landing on it."""
    if "-" in refs:
        read_piped_ref()
    store = Store(root if root is not None else default_root())
    if store.root.exists() and not store.root.is_dir():
        raise StoreError(
            f"the store {store.root} is not a directory",
            hint="pass --store DIR (or set DIDI_STORE) to a directory",
        )
    if root is None and not os.environ.get("DIDI_STORE"):
        stderr.print(f"[dim]store: {store.root.resolve()} (the default)[/dim]")
    return store


_piped: list[str] = []  # standard input is read once; every ``-`` is the same reference


def forget_piped_ref() -> None:
    _piped.clear()


def read_piped_ref() -> str:
    """The ``"artifact"`` of the JSON object a previous ``--json`` command printed."""
    if not _piped:
        _piped.append(_read_piped_ref())
    return _piped[0]


def _read_piped_ref() -> str:
    if sys.stdin.isatty():
        raise UsageError(
            "reference '-' reads standard input, but it is a terminal",
            hint="pipe in the output of a didi command run with --json",
        )
    text = sys.stdin.read().strip()
    try:
        obj = json.loads(text.splitlines()[-1] if text else "")
    except (json.JSONDecodeError, IndexError):
        raise UsageError(
            "standard input holds no JSON object",
            hint="pipe in the output of a didi command run with --json",
        ) from None
    ref = obj.get("artifact") if isinstance(obj, dict) else None
    if not ref:
        error = obj.get("error") if isinstance(obj, dict) else None
        err = error.get("message") if isinstance(error, dict) else error
        reason = f" (it failed: {err})" if isinstance(err, str) and err else ""
        raise UsageError(
            f"the previous command produced no artifact{reason}", hint="fix that command first"
        )
    if not isinstance(ref, str):
        raise UsageError(
            'standard input\'s "artifact" is not a reference',
            hint="pipe in the output of a didi command run with --json",
        )
    return ref


def resolve(store: Store, ref: str) -> Artifact:
    return store.resolve(read_piped_ref() if ref == "-" else ref)


def emit_json(obj: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(obj, sort_keys=True) + "\n")
    sys.stdout.flush()


class _Count(ProgressColumn):
    """done/total, or bytes for a download."""

    def __init__(self) -> None:
        super().__init__()
        self._bytes, self._count = DownloadColumn(), MofNCompleteColumn()

    def render(self, task: Task) -> Text:
        column = self._bytes if task.fields.get("unit") == "bytes" else self._count
        return column.render(task)


class Bars:
    """Draws every phase the library reports (``didi_cli.progress``) as a bar on stderr:
    one live display shared by nested phases, the metrics last so that a narrow terminal
    cuts them before the count and the ETA."""

    def __init__(self, console: Console | None = None) -> None:
        self._console = console or stderr
        self._live: Progress | None = None
        self._open = 0

    @contextmanager
    def __call__(self, description: str, total: int | None, unit: str) -> Iterator[Advance]:
        if self._live is None:
            self._live = Progress(
                TextColumn("{task.description}"),
                BarColumn(bar_width=20),
                _Count(),
                TimeRemainingColumn(),
                TextColumn(
                    "{task.fields[metrics]}",
                    table_column=Column(no_wrap=True),
                ),
                console=self._console,
                transient=True,
                speed_estimate_period=3600.0,  # slow steps still get an ETA
            )
            self._live.start()
        live = self._live
        self._open += 1
        task = live.add_task(description, total=total, metrics="", unit=unit)
        started = False

        # what the description, bar, count and ETA leave of the line: the metrics get it,
        # cut short, so that a narrow terminal never squeezes the count
        count = 2 * len(str(total)) + 1 if total else 8
        room = self._console.width - len(description) - count - 20 - 8 - 5

        def advance(done: int, metrics: Mapping[str, float] | None = None) -> None:
            nonlocal started
            text = _metrics(metrics) if metrics else live.tasks[task].fields["metrics"]
            if len(text) > room:
                text = text[: max(room - 1, 0)] + "…" if room > 1 else ""
            if not started:  # a resumed phase starts mid-way: no jump in the speed estimate
                live.reset(task, completed=done, total=total, metrics=text, unit=unit)
                started = True
            else:
                live.update(task, completed=done, metrics=text)

        try:
            yield advance
        finally:
            live.remove_task(task)
            self._open -= 1
            if self._open == 0:
                live.stop()
                self._live = None


def _metrics(metrics: Mapping[str, float]) -> str:
    return " ".join(f"{k.split('/')[-1]}={v:.3g}" for k, v in metrics.items())


@contextmanager
def bars() -> Iterator[None]:
    """Bars for the library's phases while a command runs, when stderr is a terminal."""
    if not stderr.is_terminal:
        yield
        return
    previous = progress.listen(Bars())
    try:
        yield
    finally:
        progress.listen(previous)


@contextmanager
def progress_bar(
    description: str, *, bytes_: bool = False
) -> Iterator[Callable[[int, int | None], None]]:
    """Yields update(done, total) for callers that learn the total as they go."""
    opened: list[Any] = []
    with contextlib.ExitStack() as stack:

        def update(done: int, total: int | None) -> None:
            if not opened:
                opened.append(
                    stack.enter_context(
                        progress.phase(description, total, unit="bytes" if bytes_ else "")
                    )
                )
            opened[0](done)

        yield update


# not a config key: where the curves go changes nothing in a run, so --resume may switch it
LoggerOpt = Annotated[
    str,
    typer.Option(
        "--logger",
        help="Also send the metrics to tensorboard | wandb | mlflow (default: csv, the"
        " artifacts' own files only).",
        envvar="DIDI_LOGGER",
        show_envvar=True,
    ),
]


def watch(store: Store, logger: str) -> None:
    """Refuses a logger that cannot run, else names once where its curves can be watched
    (``didi evaluate --logger`` too)."""
    from didi_cli.train.loggers import require, watch_hint

    require(logger)
    hint = watch_hint(logger, store.root)
    if hint:
        stderr.print(f"[dim]curves: {hint}[/dim]", soft_wrap=True)
