"""A tiny objective for the training loop's tests."""

from __future__ import annotations

import torch
from torch import nn


class TinyObjective:
    """A one-weight objective, seeded alike every time: enough for the training loop to
    log, checkpoint and resume (tests/train)."""

    def __init__(self) -> None:
        torch.manual_seed(0)
        self.net = nn.Linear(1, 1)
        self.opt = torch.optim.SGD(self.net.parameters(), lr=0.1)

    def modules(self) -> dict[str, nn.Module]:
        return {"net": self.net}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"net": self.opt}

    def step(self, t: int) -> dict[str, float]:
        loss = self.net(torch.ones(1, 1)).pow(2).mean()
        self.opt.zero_grad()
        loss.backward()
        self.opt.step()
        return {"loss": loss.item()}

    def validate(self) -> dict[str, float]:
        return {}
