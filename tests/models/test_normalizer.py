"""The normaliser: [-1, 1] per feature, and a constant feature stays its constant."""

from __future__ import annotations

import numpy as np
import torch

from didi_cli.models.normalizer import Normalizer


def test_it_round_trips_and_holds_a_constant_feature_at_its_value() -> None:
    rows = np.array([[0.0, 5.0, -0.0064], [2.0, 9.0, -0.0064], [1.0, 7.0, -0.0064]])
    norm = Normalizer.fit(rows)
    x = torch.as_tensor(rows, dtype=torch.float32)
    z = norm.normalize(x)
    assert float(z[:, :2].abs().max()) == 1.0 and float(z[:, 2].abs().max()) == 0.0
    torch.testing.assert_close(norm.unnormalize(z), x)
    # a model's small error in normalised units: a raw error in the moving features, none
    # in the one the data never moves (its unit is 0.5: it would be a raw drift of 0.005)
    back = norm.unnormalize(z + 0.01)
    torch.testing.assert_close(back[:, 2], x[:, 2], rtol=0, atol=0)
    assert float((back[:, :2] - x[:, :2]).abs().min()) > 0
    torch.testing.assert_close(norm.units(), torch.tensor([1.0, 2.0, 0.5]))
