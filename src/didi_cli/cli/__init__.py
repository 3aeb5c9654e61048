"""The ``didi`` command line: a thin layer that parses, calls the library, and prints."""

from __future__ import annotations

import json
import os
import sys

import typer
from rich.markup import escape

from didi_cli import __version__
from didi_cli.cli import artifacts, doctor, evaluate, fetch, finetune, skill_space, train
from didi_cli.cli.common import stderr
from didi_cli.errors import DidiError, ExitCode

app = typer.Typer(
    name="didi",
    help="Diverse, controllable skills from label-free offline behaviour data (DIDI).\n\n"
    "Add --debug anywhere to see full tracebacks.",
    no_args_is_help=True,
    add_completion=False,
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


def main() -> None:
    """Entry point: runs the app and turns DidiError into one line and an exit code."""
    argv = sys.argv[1:]
    debug = "--debug" in argv or os.environ.get("DIDI_DEBUG") == "1"
    argv = [a for a in argv if a != "--debug"]
    try:
        app(args=argv, prog_name="didi")
    except DidiError as exc:
        if debug:
            raise
        _fail(exc.one_line(), exc.code, json_mode="--json" in argv)
    except Exception as exc:  # a bug: say so in one line unless debugging
        if debug:
            raise
        _fail(
            f"internal error: {type(exc).__name__}: {exc} (rerun with --debug and report it)",
            ExitCode.INTERNAL,
            json_mode="--json" in argv,
        )


def _fail(line: str, code: ExitCode, *, json_mode: bool) -> None:
    stderr.print(f"[bold red]error:[/bold red] {escape(line)}", soft_wrap=True)
    if json_mode:
        sys.stdout.write(
            json.dumps({"artifact": None, "error": {"code": int(code), "message": line}}) + "\n"
        )
    sys.exit(int(code))
