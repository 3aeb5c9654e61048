"""docs/method.md's settings tables say what the config models say, and every key there
is used or measured somewhere (a test, a shipped config, a script, a benchmark, results)."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("knob_table", ROOT / "scripts" / "knob_table.py")
assert spec is not None and spec.loader is not None
knob_table = importlib.util.module_from_spec(spec)
spec.loader.exec_module(knob_table)


def _table(name: str) -> list[list[str]]:
    doc = (ROOT / "docs" / "method.md").read_text()
    block = next(m for m in knob_table.BLOCK.finditer(doc) if m["name"] == name)
    lines = block["body"].strip().splitlines()[2:]
    return [[c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]] for line in lines]


@pytest.mark.parametrize("name", list(knob_table.MODELS))
def test_the_settings_table_matches_its_config_model(name: str) -> None:
    shown = [(key.strip("`"), default, text) for key, default, text, _ in _table(name)]
    assert shown == knob_table.rows(knob_table.MODELS[name]), (
        "docs/method.md is out of date: run python scripts/knob_table.py"
    )


@pytest.mark.parametrize("name", list(knob_table.MODELS))
def test_every_setting_is_used_or_measured_somewhere(name: str) -> None:
    unused = [key for key in knob_table.MODELS[name].model_fields if not knob_table.users(key)]
    assert unused == [], f"nothing uses {unused}: test, measure or remove them"


def test_the_readme_is_a_manual_not_a_notebook() -> None:
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 260
    assert not re.search(r"\b(round|earlier defaults)\b", readme, re.I)


def test_no_tuning_history_in_the_code() -> None:
    history = re.compile(r"\b(tenth|ninth|eighth|seventh|sixth|fifth|fourth) round\b|"
                         r"\bround\b.*tuning|tuning\.md.*round", re.I)  # fmt: skip
    offenders = [
        f"{p.relative_to(ROOT)}:{i + 1}"
        for p in sorted((ROOT / "src").rglob("*.py"))
        for i, line in enumerate(p.read_text().splitlines())
        if history.search(line)
    ]
    assert offenders == []
