"""The ``didi`` command line: a thin layer that parses, calls the library, and prints."""

from __future__ import annotations

import errno
import json
import os
import sys
from pathlib import Path
from typing import NoReturn

import typer
from rich.markup import escape

from didi_cli.cli import artifacts, doctor, evaluate, export, fetch, finetune, skill_space, train
from didi_cli.cli.common import bars, forget_piped_ref, stderr
from didi_cli.errors import DataError, DidiError, ExitCode, UsageError, first_line
from didi_cli.store import os_error_in, write_failure
from didi_cli.version import __version__

app = typer.Typer(
    name="didi",
    help="Diverse, controllable skills from label-free offline behaviour data (DIDI).\n\n"
    "Add --debug anywhere to see full tracebacks.",
    no_args_is_help=True,
    add_completion=True,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"didi {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Show the version."
    ),
) -> None:
    pass


app.command("fetch-data")(fetch.fetch_data)
app.command("train-prior")(train.train_prior)
app.command("train-skills")(train.train_skills)
app.command("evaluate")(evaluate.evaluate)
app.command("stitch")(skill_space.stitch)
app.command("interpolate")(skill_space.interpolate)
app.command("finetune")(finetune.finetune)
app.command("list")(artifacts.list_artifacts)
app.command("show")(artifacts.show)
app.command("doctor")(doctor.doctor)
app.command("export")(export.export)


def main() -> None:
    """Entry point: runs the app and turns every failure into one line and an exit code."""
    argv = sys.argv[1:]
    debug = "--debug" in argv or os.environ.get("DIDI_DEBUG") == "1"
    argv = [a for a in argv if a != "--debug"]
    json_mode = "--json" in argv
    forget_piped_ref()  # a fresh invocation (tests call main() again in one process)
    try:
        with bars():
            code = app(args=argv, prog_name="didi", standalone_mode=False)
    except DidiError as exc:
        if debug:
            raise
        _fail(exc.one_line(), exc.code, json_mode=json_mode)
    except KeyboardInterrupt:
        _fail("interrupted", ExitCode.INTERRUPTED, json_mode=json_mode)
    except Exception as exc:
        if _is_parse_error(exc):  # bad option, missing argument, unknown command
            ctx = getattr(exc, "ctx", None)
            if type(exc).__name__ == "NoArgsIsHelpError" and ctx is not None:
                typer.echo(ctx.get_help())  # `didi` alone prints its help
                _exit(0)
            command = ctx.command_path.partition(" ")[2] if ctx is not None else ""
            hint = f"see didi {command} --help".replace("  ", " ")
            message = str(exc.format_message()).rstrip(".")  # type: ignore[attr-defined]
            _fail(f"{message}: {hint}", ExitCode.USAGE, json_mode=json_mode)
        if type(exc).__name__ == "Abort":
            _fail("interrupted", ExitCode.INTERRUPTED, json_mode=json_mode)
        if debug:
            raise
        known = _os_failure(exc)
        if known is not None:
            _fail(known.one_line(), known.code, json_mode=json_mode)
        _fail(  # a bug: say so in one line unless debugging
            f"internal error: {type(exc).__name__}: {first_line(exc)} (rerun with --debug and "
            "report it)",
            ExitCode.INTERNAL,
            json_mode=json_mode,
        )
    if code == ExitCode.INTERRUPTED:  # Ctrl-C outside a training loop
        _fail("interrupted", ExitCode.INTERRUPTED, json_mode=json_mode)
    _exit(code if isinstance(code, int) else 0)


def _exit(code: int) -> NoReturn:
    """Ends the process with ``code``; a rank of a distributed run leaves as
    ``distributed.leave`` says (looked up only where training loaded it: the CLI starts
    without torch)."""
    module = sys.modules.get("didi_cli.train.distributed")
    if module is not None:
        module.leave(code)
    sys.exit(code)


def _is_parse_error(exc: Exception) -> bool:
    """Click's usage errors (typer vendors click in newer versions, so no import of it)."""
    return callable(getattr(exc, "format_message", None)) and getattr(exc, "exit_code", 0) == 2


def _os_failure(exc: BaseException) -> DidiError | None:
    """A file-system failure the library did not name itself, as a one-line error: out of
    space or a read-only location is the store's (6), anything else about a file the
    input's (3)."""
    os_error = os_error_in(exc)
    if os_error is None:
        return None
    where = Path(os_error.filename) if os_error.filename else Path.cwd()
    failure = write_failure(os_error, where)
    if failure is not None:
        return failure
    if os_error.errno == errno.ENAMETOOLONG:
        return UsageError(f"a path is too long for the file system: {where}", hint="shorten it")
    return DataError(
        f"cannot use {where} ({os.strerror(os_error.errno or 0)})",
        hint="check the path and its permissions",
    )


def _fail(line: str, code: ExitCode, *, json_mode: bool) -> NoReturn:
    line = " ".join(line.split())  # one line, whatever the message held
    stderr.print(f"[bold red]error:[/bold red] {escape(line)}", soft_wrap=True)
    if json_mode:
        sys.stdout.write(
            json.dumps({"artifact": None, "error": {"code": int(code), "message": line}}) + "\n"
        )
        sys.stdout.flush()
    _exit(int(code))
