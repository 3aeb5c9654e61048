"""``didi export``: skills as one module (safetensors, TorchScript, ONNX), or on the Hub."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from didi_cli.cli.common import JsonOpt, StoreOpt, emit_json, open_store, resolve, stdout


def export(
    skills: Annotated[
        str,
        typer.Argument(
            help="skills/NAME or skills/NAME@vN, an artifact directory, or - for stdin."
        ),
    ],
    format_: Annotated[
        str, typer.Option("--format", help="safetensors | torchscript | onnx.")
    ] = "safetensors",
    out: Annotated[
        Path | None, typer.Option("--out", help="Directory to write the export to.")
    ] = None,
    hub_repo: Annotated[
        str | None,
        typer.Option(
            "--hub-repo", help="Push the (safetensors) export to this Hub repo, owner/name."
        ),
    ] = None,
    private: Annotated[
        bool, typer.Option("--private", help="Create the Hub repository private.")
    ] = False,
    store: StoreOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Export skills as one module: raw observations and a skill in, raw actions out."""
    from didi_cli.skills.export import export_artifact

    artifact = resolve(open_store(store, [skills]), skills)
    result = export_artifact(artifact, format_, out, hub_repo=hub_repo, private=private)
    files = [str(result.out / name) for name in result.files] if result.out else result.files
    if json_:
        emit_json(
            {
                "artifact": None,  # an export is not a store artifact
                "source": artifact.ref,
                "format": result.config["format"],
                "out": str(result.out) if result.out else None,
                "files": files,
                "hub": result.hub_url,
                "metrics": {"check/max_abs_diff": result.max_abs_diff},
            }
        )
        return
    where = str(result.out) if result.out else "a temporary directory"
    stdout.print(f"exported {artifact.ref} as {result.config['format']} to {where}", soft_wrap=True)
    for file in files:
        stdout.print(f"  {file}", soft_wrap=True)
    stdout.print(
        f"checked at batch sizes {', '.join(map(str, result.checked_batches))}: actions "
        f"within {result.max_abs_diff:.2g} of act (raw units)"
    )
    if result.hub_url:
        stdout.print(f"pushed to {result.hub_url}", soft_wrap=True)
