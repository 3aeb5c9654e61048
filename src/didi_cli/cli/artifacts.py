"""``didi list`` and ``didi show``: what the store holds."""

from __future__ import annotations

from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Column, Table

from didi_cli.cli.common import (
    JsonOpt,
    StoreOpt,
    emit_json,
    open_store,
    resolve,
    stderr,
    stdout,
)
from didi_cli.store import Manifest

_HEADLINE = ("episodes", "transitions", "obs_dim", "act_dim")


def list_artifacts(
    kind: Annotated[
        str | None, typer.Argument(help="Only this kind (dataset, prior, skills, ...).")
    ] = None,
    store: StoreOpt = None,
    json_: JsonOpt = False,
) -> None:
    """List the artifacts in the store."""
    manifests, damaged = open_store(store).scan(kind)
    for problem in damaged:
        stderr.print(f"[yellow]warning:[/yellow] {escape(problem.one_line())}", soft_wrap=True)
    if json_:
        emit_json(
            {
                "artifact": None,
                "artifacts": [_summary(m) for m in manifests],
                "damaged": [problem.one_line() for problem in damaged],
            }
        )
        return
    if not manifests:
        stdout.print("the store is empty" if kind is None else f"no {kind} artifacts")
        return
    table = Table(
        Column("reference", no_wrap=True), Column("created", no_wrap=True), "parents", "metrics"
    )
    for m in manifests:
        metrics = ", ".join(f"{k}={_num(m.metrics[k])}" for k in _HEADLINE if k in m.metrics)
        table.add_row(
            m.ref, m.created[:16].replace("T", " "), ", ".join(p.ref for p in m.parents), metrics
        )
    stdout.print(table)


def show(
    ref: Annotated[
        str, typer.Argument(help="kind/name[@vN], an artifact directory, or - for stdin.")
    ],
    verify: Annotated[
        bool, typer.Option("--verify", help="Check every file against its sha256.")
    ] = False,
    store: StoreOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Show one artifact: its manifest, lineage and, for datasets, per-dimension statistics."""
    artifact = resolve(open_store(store, [ref]), ref)
    if verify:
        artifact.verify()
    m = artifact.manifest
    if json_:
        emit_json(
            {
                "artifact": m.ref,
                "path": str(artifact.path),
                "verified": verify,
                "metrics": m.metrics,
                "manifest": m.model_dump(mode="json"),
            }
        )
        return
    stdout.print(f"[bold]{m.ref}[/bold]  {artifact.path}")
    stdout.print(
        f"created {m.created} by didi {m.didi_version}" + ("; files verified" if verify else "")
    )
    if m.info.get("description"):
        stdout.print(str(m.info["description"]))
    for p in m.parents:
        stdout.print(f"parent ({p.role}): {p.ref}  sha256 {p.sha256[:16]}...")
    stdout.print("config: " + ", ".join(f"{k}={v}" for k, v in m.config.items()))
    stdout.print("metrics: " + ", ".join(f"{k}={_num(v)}" for k, v in m.metrics.items()))
    stats = m.info.get("stats")
    if stats:
        table = Table("array", "dim", "mean", "std", "min", "max", title="per-dimension statistics")
        for array, s in stats.items():
            for d, row in enumerate(zip(s["mean"], s["std"], s["min"], s["max"], strict=True)):
                table.add_row(array, str(d), *(f"{v:.4g}" for v in row))
        stdout.print(table)
    labels = m.info.get("eval_labels")
    if labels:
        counts = ", ".join(
            f"{n}: {c}"
            for n, c in zip(labels["names"], labels["transitions_per_mode"], strict=True)
        )
        stdout.print(f"evaluation-only labels ({labels['key']}): {counts}")


def _summary(m: Manifest) -> dict[str, object]:
    return {
        "ref": m.ref,
        "kind": m.kind,
        "name": m.name,
        "version": m.version,
        "created": m.created,
        "parents": [p.ref for p in m.parents],
        "metrics": m.metrics,
    }


def _num(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else f"{value:.4g}"
