"""``didi fetch-data``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.padding import Padding
from rich.text import Text

from didi_cli.cli.common import (
    ConfigOpt,
    JsonOpt,
    SeedOpt,
    SetOpt,
    StoreOpt,
    emit_json,
    open_store,
    progress_bar,
    stderr,
    stdout,
)
from didi_cli.data.fetch import fetch
from didi_cli.data.registry import load_registry
from didi_cli.errors import UsageError
from didi_cli.store import Store, default_root


def _show_config(value: bool) -> None:
    """fetch-data's keys: an import's, and (commented out) each generator's."""
    if not value:
        return
    from didi_cli.config import as_toml
    from didi_cli.data.fetch import ImportConfig
    from didi_cli.data.generators import GENERATORS

    parts = ["# importing or downloading (--from, or a dataset with a url)", as_toml(ImportConfig)]
    for generator, (model, _) in GENERATORS.items():
        body = "\n".join(f"# {line}" for line in as_toml(model).splitlines())
        parts += [f"# a dataset made by the {generator} generator", body + "\n"]
    typer.echo("\n".join(parts), nl=False)
    raise typer.Exit()


def fetch_data(
    name: Annotated[
        str | None,
        typer.Argument(
            help="Dataset name from datasets.toml (see --list), a Minari id, or a Hugging "
            "Face Hub LeRobot dataset (OWNER/NAME, e.g. lerobot/pusht)."
        ),
    ] = None,
    from_: Annotated[
        Path | None,
        typer.Option(
            "--from",
            help="Import a local copy: D4RL HDF5, Minari or LeRobot directory, zarr dir or zip.",
        ),
    ] = None,
    fmt: Annotated[
        str | None,
        typer.Option("--format", help="d4rl | minari | zarr | lerobot (detected when left out)."),
    ] = None,
    env: Annotated[
        str | None, typer.Option("--env", help="Simulator id the data belongs to.")
    ] = None,
    list_: Annotated[
        bool, typer.Option("--list", help="List the known datasets and exit.")
    ] = False,
    force: Annotated[
        bool, typer.Option("--force", help="Publish a new version even if an identical one exists.")
    ] = False,
    download: Annotated[
        bool,
        typer.Option(
            "--download", help="Download from the dataset's url even where a copy ships with didi."
        ),
    ] = False,
    seed: SeedOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    store: StoreOpt = None,
    show_config: Annotated[
        bool,
        typer.Option(
            "--show-config",
            is_eager=True,
            callback=_show_config,
            help="Print every config key with its default and help (TOML, as --config reads it).",
        ),
    ] = False,
    json_: JsonOpt = False,
) -> None:
    """Fetch a dataset (download, import or generate) into the store as dataset/NAME."""
    if list_:
        _list(Store(store if store is not None else default_root()), json_)
        return
    if name is None:
        raise UsageError("fetch-data needs a dataset NAME", hint="see `didi fetch-data --list`")
    st = open_store(store)
    with progress_bar("download", bytes_=True) as dl, progress_bar("generate") as eps:
        result = fetch(
            st,
            name,
            from_path=from_,
            fmt=fmt,
            env=env,
            seed=seed,
            config_file=config,
            sets=tuple(set_ or ()),
            force=force,
            download_copy=download,
            log=lambda msg: stderr.print(escape(msg)),
            download_progress=dl,
            episode_progress=eps,
        )
    manifest = result.artifact.manifest
    if json_:
        emit_json(
            {
                "artifact": manifest.ref,
                "path": str(result.artifact.path),
                "reused": result.reused,
                "metrics": manifest.metrics,
            }
        )
        return
    stdout.print(f"{manifest.ref}  {result.artifact.path}")
    m = manifest.metrics
    stdout.print(
        f"{int(m['episodes'])} episodes, {int(m['transitions'])} transitions, "
        f"obs_dim {int(m['obs_dim'])}, act_dim {int(m['act_dim'])}; see `didi show {manifest.ref}`"
    )


def _list(store: Store, json_: bool) -> None:
    registry = load_registry()
    have = {m.name for m in store.list("dataset")}
    if json_:
        emit_json(
            {
                "artifact": None,
                "datasets": [
                    {**e.model_dump(exclude={"params"}), "in_store": e.name in have}
                    for e in registry.values()
                ],
            }
        )
        return
    # a name line and an indented description: readable at any terminal width, where a
    # five-column table wraps the description a word per line below 80 columns
    for e in registry.values():
        where = "ships with didi" if e.bundled else e.format
        facts = ", ".join(x for x in (where, e.env, "in the store" if e.name in have else "") if x)
        stdout.print(f"[bold]{escape(e.name)}[/bold]  [dim]{escape(facts)}[/dim]")
        stdout.print(Padding(Text(e.description), (0, 0, 0, 4)))
