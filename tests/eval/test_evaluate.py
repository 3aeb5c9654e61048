"""Parts of the evaluation that need no trained skills."""

from __future__ import annotations

import numpy as np

from didi_cli.eval.evaluate import _executed_segments
from didi_cli.eval.rollout import Rollouts


def test_executed_segments_are_the_first_steps_as_taken_and_skip_short_episodes() -> None:
    obs = np.arange(3 * 7 * 2, dtype=float).reshape(3, 7, 2)  # 3 episodes, up to 6 steps
    actions = -np.arange(3 * 6, dtype=float).reshape(3, 6, 1)
    lengths = np.array([6, 3, 4])
    r = Rollouts(obs, actions, np.zeros((3, 6)), lengths, np.zeros(3, bool), [{}] * 3)
    short = Rollouts(
        obs[:, :3], actions[:, :2], np.zeros((3, 2)), np.full(3, 2), r.success, [{}] * 3
    )
    segments = _executed_segments([r, short, r], horizon=4)
    assert segments.shape == (4, 4, 3)  # episodes 0 and 2 of r, twice; rows (state, action)
    assert _executed_segments([short], horizon=4).shape[0] == 0
    np.testing.assert_array_equal(segments[1, :, :2], obs[2, :4])
    np.testing.assert_array_equal(segments[1, :, 2], actions[2, :4, 0])
