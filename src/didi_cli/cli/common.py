"""What every command shares: options, output (one JSON object or tables), progress."""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable, Iterator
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
    TextColumn,
    TimeRemainingColumn,
    TransferSpeedColumn,
)

from didi_cli.errors import StoreError, UsageError
from didi_cli.store import Artifact, Store, default_root

StoreOpt = Annotated[
    Path | None,
    typer.Option("--store", help="Artifact store root [env: DIDI_STORE; default: ./artifacts]."),
]
JsonOpt = Annotated[
    bool,
    typer.Option("--json", help="Print exactly one JSON object on stdout (logs go to stderr)."),
]
SeedOpt = Annotated[int | None, typer.Option("--seed", help="Random seed.")]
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

StepsOpt = Annotated[
    int | None, typer.Option("--steps", help="Training steps (total, also on --resume).")
]
DeviceOpt = Annotated[str, typer.Option("--device", help="cpu | cuda | auto.")]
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


def open_store(root: Path | None) -> Store:
    """The store of --store, else DIDI_STORE, else ./artifacts; the last is named on stderr
    (nobody chose it), so that a user finds what was written."""
    store = Store(root if root is not None else default_root())
    if store.root.exists() and not store.root.is_dir():
        raise StoreError(
            f"the store {store.root} is not a directory",
            hint="pass --store DIR (or set DIDI_STORE) to a directory",
        )
    if root is None and not os.environ.get("DIDI_STORE"):
        stderr.print(f"[dim]store: {store.root.resolve()} (the default)[/dim]")
    return store


def read_piped_ref() -> str:
    """The ``"artifact"`` of the JSON object a previous ``--json`` command printed."""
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


@contextmanager
def training_bar(description: str) -> Iterator[Callable[[int, int, dict[str, float]], None]]:
    """Yields update(step, total, metrics): a bar with the latest losses and ETA on a terminal."""
    if not stderr.is_terminal:
        yield lambda step, total, metrics: None
        return
    columns = [
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[losses]}"),
    ]
    with Progress(*columns, console=stderr, transient=True) as bar:
        task = bar.add_task(description, total=None, losses="")

        def update(step: int, total: int, metrics: dict[str, float]) -> None:
            if step % 5 == 0 or step == total:
                losses = " ".join(f"{k.split('/')[-1]}={v:.4g}" for k, v in metrics.items())
                bar.update(task, completed=step, total=total, losses=losses)

        yield update


@contextmanager
def progress_bar(
    description: str, *, bytes_: bool = False
) -> Iterator[Callable[[int, int | None], None]]:
    """Yields update(done, total). Draws on stderr only when stderr is a terminal."""
    if not stderr.is_terminal:
        yield lambda done, total: None
        return
    columns = [TextColumn("{task.description}"), BarColumn()]
    columns += [DownloadColumn(), TransferSpeedColumn()] if bytes_ else [MofNCompleteColumn()]
    columns.append(TimeRemainingColumn())
    with Progress(*columns, console=stderr, transient=True) as bar:
        task = bar.add_task(description, total=None)

        def update(done: int, total: int | None) -> None:
            bar.update(task, completed=done, total=total)

        yield update
