"""--show-config: every key with its default and a line of help, in the TOML --config reads."""

from __future__ import annotations

import tomllib
from collections.abc import Callable

import pytest
from pydantic import BaseModel

from conftest import Result
from didi_cli.eval.evaluate import EvalConfig
from didi_cli.eval.interpolate import InterpolateConfig
from didi_cli.eval.stitch import StitchConfig
from didi_cli.finetune.search import FinetuneConfig
from didi_cli.models.diffusion import PriorConfig
from didi_cli.skills.config import SkillConfig

Didi = Callable[..., Result]


@pytest.mark.parametrize(
    ("command", "model"),
    [("train-prior", PriorConfig), ("train-skills", SkillConfig), ("evaluate", EvalConfig),
     ("stitch", StitchConfig), ("interpolate", InterpolateConfig), ("finetune", FinetuneConfig)],
)  # fmt: skip
def test_the_printed_config_is_the_defaults_and_reads_back(
    didi: Didi, command: str, model: type[BaseModel]
) -> None:
    out = didi(command, "--show-config")  # no other option needed, not even a required one
    assert out.code == 0, out.stderr
    assert model.model_validate(tomllib.loads(out.stdout)) == model()
    lines = out.stdout.splitlines()
    for key, field in model.model_fields.items():
        shown = [i for i, line in enumerate(lines) if line.split(" = ")[0].lstrip("# ") == key]
        assert shown or f"[{key}]" in lines, key
        if shown and field.description:
            assert lines[shown[0] - 1] == f"# {field.description}"


def test_fetch_data_shows_the_import_keys_and_each_generator(didi: Didi) -> None:
    out = didi("fetch-data", "--show-config")
    assert out.code == 0
    assert tomllib.loads(out.stdout) == {}  # every import key defaults to unset
    assert '# shape = "T"' in out.stdout and "# episodes = 160" in out.stdout
