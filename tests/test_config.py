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


def test_a_shipped_config_is_named_and_every_one_is_valid_for_train_skills(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from didi_cli.config import shipped_configs
    from didi_cli.skills.config import SkillConfig

    assert "locomotion" in shipped_configs()
    for name in shipped_configs():  # a key a shipped file misspells fails here, not for users
        resolve(SkillConfig, config_file=Path(name))
    loco = resolve(SkillConfig, config_file=Path("locomotion"), sets=["prior_weight=70"])
    assert loco.act_by == "plan" and loco.prior_weight == 70.0  # --set still wins
    monkeypatch.chdir(tmp_path)
    (tmp_path / "locomotion").write_text("prior_weight = 5.0\n")  # a file of that name wins
    assert resolve(SkillConfig, config_file=Path("locomotion")).prior_weight == 5.0
    with pytest.raises(UsageError) as err:
        resolve(SkillConfig, config_file=Path("nope"))
    assert "locomotion" in (err.value.hint or "")


@pytest.mark.parametrize("imitation_only", ["modes=3", "history=2", "horizon=16", "ema_decay=0.9"])
def test_an_imitations_settings_are_refused_where_no_imitation_reads_them(
    imitation_only: str,
) -> None:
    from didi_cli.skills.config import SkillConfig

    key = imitation_only.split("=")[0]
    assert resolve(SkillConfig, sets=["method=single", imitation_only]).method == "single"
    # DIDI, and single with a reward (DIDI's objective with one skill), read none of them
    for method in (["method=didi"], ["method=single", "reward_weight=0.5"]):
        with pytest.raises(UsageError, match=key):
            resolve(SkillConfig, sets=[*method, imitation_only])
