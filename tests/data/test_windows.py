"""Segments cut from episodes: full windows, windows padded at the end, rows before."""

from __future__ import annotations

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
