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
    # worked out by hand from D4RL's REF_MIN_SCORE / REF_MAX_SCORE (method.md section 8),
    # so a wrong constant in the table fails here
    assert normalized_score("HalfCheetah-v4", 5000.0) == pytest.approx(42.530027, abs=1e-6)
    assert normalized_score("hopper-medium-v2", 1616.0) == pytest.approx(50.276109, abs=1e-6)
    assert normalized_score("walker2d-medium-replay-v2", 3000.0) == pytest.approx(
        65.314439, abs=1e-6
    )


def test_names_map_to_their_environment() -> None:
    assert locomotion_name("halfcheetah_medium_replay-v2") == "halfcheetah"
    assert locomotion_name("didi/PushT-v0") is None
