"""The import graph: no cycles, and each layer imports only the layers below it.

    cli -> report -> eval, finetune -> skills -> models
    train -> skills, data, models, store        (eval and train never import each other)

Every import counts, also the ones inside functions (those can hide a cycle).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "didi_cli"


def _module(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _graph() -> dict[str, set[str]]:
    modules = {_module(p): p for p in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text())):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                # `from didi_cli.x import y` imports the module didi_cli.x.y where there is
                # one, else (a name defined in it) didi_cli.x
                targets = [
                    f"{node.module}.{a.name}"
                    if f"{node.module}.{a.name}" in modules
                    else node.module
                    for a in node.names
                ]
            for target in targets:
                if target in modules and target != name:
                    graph[name].add(target)
    return graph


def _layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "didi_cli"


GRAPH = _graph()


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt) :], nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_the_graph_is_read() -> None:
    assert "didi_cli.skills.load" in GRAPH["didi_cli.train.didi"]
    assert "didi_cli.store" in GRAPH["didi_cli.skills.load"]


def test_no_module_imports_itself_back() -> None:
    assert _cycle(GRAPH) is None, " -> ".join(_cycle(GRAPH) or [])


def test_no_layer_imports_itself_back() -> None:
    layers: dict[str, set[str]] = {}
    for module, targets in GRAPH.items():
        mine = _layer(module)
        if module in ("didi_cli", "didi_cli.api"):  # re-exports of the layers below
            continue
        layers.setdefault(mine, set()).update(_layer(t) for t in targets if _layer(t) != mine)
    assert _cycle(layers) is None, " -> ".join(_cycle(layers) or [])


@pytest.mark.parametrize(
    ("low", "high"),
    [("eval", "train"), ("train", "eval"), ("models", "cli"), ("models", "eval"),
     ("models", "train"), ("data", "cli"), ("data", "eval"), ("data", "train"),
     ("skills", "train"), ("skills", "eval"), ("skills", "cli"), ("eval", "report"),
     ("eval", "cli"), ("train", "cli"), ("report", "cli"), ("models", "skills"),
     ("data", "skills")],
)  # fmt: skip
def test_a_layer_does_not_reach_up(low: str, high: str) -> None:
    offenders = sorted(
        f"{m} -> {t}"
        for m, targets in GRAPH.items()
        if _layer(m) == low
        for t in targets
        if _layer(t) == high
    )
    assert offenders == []


def test_nothing_but_the_entry_points_imports_the_package_root() -> None:
    importers = sorted(m for m, targets in GRAPH.items() if "didi_cli" in targets)
    assert importers == [], importers
