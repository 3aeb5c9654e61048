"""Writes the knob tables of docs/method.md from the config models.

Each table sits between ``<!-- knobs:NAME -->`` and ``<!-- /knobs -->`` and has a row per
key: the key, its default, its one line of help (the field's description), and where it
is used or measured: the tests, shipped configs, scripts, benchmarks and results files
that name it. A key nothing names has not earned its place; ``tests/test_docs.py`` fails
on it, and on a table that no longer matches its model.

    python scripts/knob_table.py          # rewrite the tables in docs/method.md
    python scripts/knob_table.py --check  # exit 1 when they are out of date
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from pydantic import BaseModel

from didi_cli.config import toml_value
from didi_cli.models.diffusion import PriorConfig
from didi_cli.skills.config import PlannerConfig, SkillConfig

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "method.md"
MODELS: dict[str, type[BaseModel]] = {
    "PriorConfig": PriorConfig,
    "SkillConfig": SkillConfig,
    "PlannerConfig": PlannerConfig,
}
WHERE = ("tests", "src/didi_cli/configs", "scripts", "benchmarks", "results")
BLOCK = re.compile(r"(<!-- knobs:(?P<name>\w+) -->\n)(?P<body>.*?)(<!-- /knobs -->)", re.S)


def users(key: str) -> list[str]:
    """Files outside the package that name ``key`` as a word (this script aside)."""
    pattern = re.compile(rf"(?<![\w-]){re.escape(key)}(?![\w-])")
    found = []
    for folder in WHERE:
        for path in sorted((ROOT / folder).rglob("*")):
            if path.suffix not in (".py", ".toml", ".md") or path.name == "knob_table.py":
                continue
            if pattern.search(path.read_text(errors="replace")):
                found.append(path.relative_to(ROOT).as_posix())
    return found


def rows(model: type[BaseModel]) -> list[tuple[str, str, str]]:
    """(key, default, help) per field, as the table shows them."""
    out = []
    for key, field in model.model_fields.items():
        default = field.get_default(call_default_factory=True)
        shown = "(unset)" if default is None else toml_value(default)
        if isinstance(default, BaseModel):
            shown = "(table)"
        out.append((key, f"`{shown}`", (field.description or "").replace("|", "\\|")))
    return out


def table(model: type[BaseModel]) -> str:
    lines = ["| key | default | what it does | used or measured in |", "|---|---|---|---|"]
    for key, default, text in rows(model):
        where = users(key)
        shown = ", ".join(where[:3]) + (f" (+{len(where) - 3})" if len(where) > 3 else "")
        lines.append(f"| `{key}` | {default} | {text} | {shown} |")
    return "\n".join(lines) + "\n"


def render(doc: str) -> str:
    return BLOCK.sub(lambda m: m.group(1) + table(MODELS[m["name"]]) + m.group(4), doc)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true")
    args = parser.parse_args()
    doc = DOC.read_text()
    fresh = render(doc)
    if args.check:
        sys.exit(0 if fresh == doc else 1)
    DOC.write_text(fresh)


if __name__ == "__main__":
    main()
