"""reproduce_diversity.py rewrites only the sections of the datasets it ran."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

SCRIPTS = Path(__file__).resolve().parents[2] / "scripts"


def test_a_run_of_one_dataset_keeps_the_other_sections(tmp_path: Path) -> None:
    sys.path.insert(0, str(SCRIPTS))
    try:
        script = importlib.import_module("reproduce_diversity")
    finally:
        sys.path.remove(str(SCRIPTS))
    report = tmp_path / "diversity.md"
    old = {"push-t-mix": "push table\n", "Commands": "```\ndidi ...\n```\n"}
    report.write_text(script.compose("# Diversity\n\nold run", old))
    header, sections = script.read_sections(report)
    assert header.strip() == "# Diversity\n\nold run"
    assert {k: v.strip() for k, v in sections.items()} == {k: v.strip() for k, v in old.items()}
    sections["kitchen-mix"] = "kitchen table"
    text = script.compose(header, sections)
    assert text.index("## push-t-mix") < text.index("## kitchen-mix") < text.index("## Commands")
    assert "push table" in text and "old run" in text
    assert script.skills_of("kitchen-mix", None) == 7 and script.skills_of("push-t-mix", None) == 4
    assert script.skills_of("kitchen-mix", 14) == 14
