"""The training loop: one process at a time per run."""

from __future__ import annotations

import fcntl
from pathlib import Path

import pytest
import torch
from torch import nn

from didi_cli.errors import UsageError
from didi_cli.train.loop import hold_run, lock_file, train


class _Tiny:
    """A one-weight objective: enough for the loop to run and checkpoint."""

    def __init__(self) -> None:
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


def _run(directory: Path, *, resume: bool = False, fresh: bool = False) -> int:
    with hold_run(directory):
        result = train(
            _Tiny(),
            directory=directory,
            config={},
            steps=4,
            checkpoint_every=2,
            val_every=2,
            resume=resume,
            fresh=fresh,
        )
    return result.steps


def test_a_run_held_by_another_process_is_left_alone(tmp_path: Path) -> None:
    directory = tmp_path / ".runs" / "prior-x"
    directory.mkdir(parents=True)
    (directory / "checkpoint.pt").write_bytes(b"the other process's")
    with lock_file(directory).open("a+") as other:
        fcntl.flock(other, fcntl.LOCK_EX | fcntl.LOCK_NB)
        other.write("4242")
        other.flush()
        with pytest.raises(UsageError, match=r"another didi process \(pid 4242\)"):
            _run(directory, fresh=True)
        assert (directory / "checkpoint.pt").read_bytes() == b"the other process's"
        fcntl.flock(other, fcntl.LOCK_UN)
    assert _run(directory, fresh=True) == 4  # free again: --fresh starts over
    assert _run(directory, resume=True) == 4  # and released after a run
