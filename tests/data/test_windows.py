"""Segments cut from episodes: full windows, windows padded at the end, rows before."""

from __future__ import annotations

import itertools

import numpy as np
import torch

from didi_cli.data.episodes import Episodes
from didi_cli.data.windows import make_segments
from didi_cli.models.normalizer import Normalizer
from didi_cli.train.prior import SegmentBatches
from helpers import episode_arrays


def _episodes() -> Episodes:
    arrays = episode_arrays([5, 7], obs_dim=2, act_dim=1)
    arrays["observations"][:, 0] = np.arange(12)  # a row's first column is its index
    return Episodes(**arrays)


def test_full_windows_stay_inside_their_episode() -> None:
    seg = make_segments(_episodes(), 4)
    assert seg.starts.tolist() == [0, 1, 5, 6, 7, 8]


def test_padded_windows_start_at_every_step_and_repeat_the_last_row() -> None:
    seg = make_segments(_episodes(), 4, pad_end=True)
    assert seg.starts.tolist() == list(range(12))
    rows = seg.gather(np.arange(12))[:, :, 0]
    assert rows[3].tolist() == [3, 4, 4, 4]  # episode 0 ends at row 4
    assert rows[10].tolist() == [10, 11, 11, 11]
    assert rows[1].tolist() == [1, 2, 3, 4]


def test_the_rows_before_a_segment_stop_at_its_episodes_first() -> None:
    seg = make_segments(_episodes(), 4, pad_end=True)
    norm = Normalizer(3)  # identity until fitted
    batches = SegmentBatches(seg, norm, torch.device("cpu"))
    past = batches.past(torch.tensor([0, 1, 6, 9]), 2)[..., 0]
    assert past.tolist() == [[0, 0], [0, 0], [5, 5], [7, 8]]
    assert batches.take(torch.tensor([3]))[0, :, 0].tolist() == [3, 4, 4, 4]


def test_numbered_windows_are_every_window_of_every_episode_in_order() -> None:
    lengths = [5, 1, 2, 9, 4, 3]  # episodes shorter than the horizon hold no full window
    arrays = episode_arrays(lengths, obs_dim=2, act_dim=1)
    arrays["observations"][:, 0] = np.arange(sum(lengths))
    episodes = Episodes(**arrays)
    bounds = np.cumsum([0, *lengths])
    for pad in (False, True):
        seg = make_segments(episodes, 3, pad_end=pad)
        every = [
            a + j
            for a, b in itertools.pairwise(bounds)
            for j in range((b - a) if pad else b - a - 2)
        ]
        assert len(seg) == len(every)
        assert seg.starts.tolist() == every
        batches = SegmentBatches(seg, Normalizer(3), torch.device("cpu"))
        taken = batches.take(torch.arange(len(seg)))
        np.testing.assert_array_equal(taken.numpy(), seg.gather(np.arange(len(seg))))
        held = seg.subset(np.array([0, 3]))
        assert held.starts.tolist() == [s for s in every if s < 5 or 8 <= s < 17]
