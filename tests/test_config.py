from __future__ import annotations

from pathlib import Path

import pytest

from didi_cli.config import Config, parse_set, resolve
from didi_cli.errors import UsageError


class Toy(Config):
    episodes: int = 10
    shape: str = "T"
    rate: float = 0.5


def test_parse_set_reads_toml_literals_and_dotted_keys() -> None:
    assert parse_set(["a=1", "b=x", "c.d=2.5", "e=true", 'f="quoted"']) == {
        "a": 1,
        "b": "x",
        "c": {"d": 2.5},
        "e": True,
        "f": "quoted",
    }


def test_later_sources_win(tmp_path: Path) -> None:
    file = tmp_path / "c.toml"
    file.write_text("episodes = 20\nshape = 'F'\n")
    conf = resolve(
        Toy,
        preset={"episodes": 5, "rate": 0.1},
        config_file=file,
        sets=["shape=7"],
        overrides={"rate": None},
    )
    assert conf == Toy(episodes=20, shape="7", rate=0.1)


def test_unknown_key_lists_valid_ones() -> None:
    with pytest.raises(UsageError, match="unknown config key 'bogus'") as info:
        resolve(Toy, sets=["bogus=1"])
    assert "episodes, shape, rate" in info.value.one_line()


def test_bad_value_and_bad_syntax() -> None:
    with pytest.raises(UsageError, match="config key 'episodes'"):
        resolve(Toy, sets=["episodes=many"])
    with pytest.raises(UsageError, match="key=value"):
        parse_set(["novalue"])
    with pytest.raises(UsageError, match="not found"):
        resolve(Toy, config_file=Path("/nonexistent.toml"))
