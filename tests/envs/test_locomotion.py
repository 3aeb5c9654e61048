"""D4RL's normalised score."""

from __future__ import annotations

import numpy as np
import pytest

from didi_cli.envs.locomotion import D4RL_REFERENCE, locomotion_name, normalized_score


@pytest.mark.parametrize("name", sorted(D4RL_REFERENCE))
def test_the_reference_returns_score_0_and_100(name: str) -> None:
    low, high = D4RL_REFERENCE[name]
    np.testing.assert_allclose(normalized_score(name, [low, high]), [0.0, 100.0])


def test_known_returns_give_d4rl_values() -> None:
    # 100 * (R - min) / (max - min) with D4RL's reference returns
    assert normalized_score("HalfCheetah-v4", 5000.0) == pytest.approx(
        100 * (5000.0 + 280.178953) / (12135.0 + 280.178953)
    )
    assert normalized_score("hopper-medium-v2", 1616.0) == pytest.approx(
        100 * (1616.0 + 20.272305) / (3234.3 + 20.272305)
    )
    assert float(normalized_score("Walker2d-v5", 4592.3)) == pytest.approx(100.0)


def test_names_map_to_their_environment() -> None:
    assert locomotion_name("halfcheetah_medium_replay-v2") == "halfcheetah"
    assert locomotion_name("didi/PushT-v0") is None
