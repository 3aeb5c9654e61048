"""The training loop: one process at a time per run, runs that stop cleanly, metrics that
survive a kill."""

from __future__ import annotations

import fcntl
import os
import signal
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

import pytest
import torch

from didi_cli import progress
from didi_cli.errors import StoreError, UsageError
from didi_cli.progress import Advance
from didi_cli.store import Store
from didi_cli.train.loop import (
    Diverged,
    Interrupted,
    hold_run,
    lock_file,
    read_metrics,
    run_dir,
    train,
)
from train.tiny import TinyObjective


def _run(directory: Path, *, resume: bool = False, fresh: bool = False) -> int:
    with hold_run(directory):
        result = train(
            TinyObjective(),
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


class _Diverging(TinyObjective):
    """Its loss turns NaN at step ``at`` (1-based), as a too-high learning rate makes it."""

    def __init__(self, at: int) -> None:
        super().__init__()
        self.at = at

    def step(self, t: int) -> dict[str, float]:
        metrics = super().step(t)
        return {"loss": float("nan")} if t + 1 >= self.at else metrics


def test_a_nan_loss_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path: Path) -> None:
    directory = tmp_path / ".runs" / "prior-x"
    with hold_run(directory), pytest.raises(Diverged, match="diverged at step 7: loss is nan"):
        train(_Diverging(at=7), directory=directory, config={}, steps=10, checkpoint_every=5,
              val_every=100, resume=False, fresh=False)  # fmt: skip
    saved = torch.load(directory / "checkpoint.pt", weights_only=True)
    assert saved["step"] == 5  # the step-5 checkpoint, nothing of the NaN steps
    assert all(torch.isfinite(v).all() for v in saved["modules"]["net"].values())
    assert not (directory / "checkpoint.tmp").exists()


class _TensorMetrics(TinyObjective):
    """Metrics as 0-d tensors not yet read, as the real objectives return them; NaN from
    step ``at`` (1-based)."""

    def __init__(self, at: int = 10**9) -> None:
        super().__init__()
        self.at = at

    def step(self, t: int) -> dict[str, float | torch.Tensor]:  # type: ignore[override]
        loss = torch.tensor(super().step(t)["loss"])
        return {"loss": loss * float("nan") if t + 1 >= self.at else loss}


def test_metrics_off_the_host_are_read_only_where_they_are_logged_or_kept(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import didi_cli.train.loop as loop

    read_at: list[int] = []
    values = loop.metric_values

    def counted(metrics: loop.Metrics) -> dict[str, float]:
        read_at.append(len(read_at))
        return values(metrics)

    monkeypatch.setattr(loop, "_on_host", lambda metrics: False)  # as on a GPU
    monkeypatch.setattr(loop, "metric_values", counted)
    directory = tmp_path / ".runs" / "prior-x"
    with hold_run(directory):
        train(_TensorMetrics(), directory=directory, config={}, steps=12, checkpoint_every=5,
              val_every=4, resume=False, fresh=False, log_every=3)  # fmt: skip
    # logged 3, 6, 9, 12; validated 4, 8, 12; checkpointed 5, 10: read at 8 steps of 12
    assert len(read_at) == 8
    assert [r[0] for r in read_metrics(directory / "metrics.csv") if r[1] == "loss"] == [
        3, 6, 9, 12
    ]  # fmt: skip
    # found at the next step that reads them, before any checkpoint holds it
    directory = tmp_path / ".runs" / "prior-y"
    with hold_run(directory), pytest.raises(Diverged, match="diverged at step 8: loss is nan"):
        train(_TensorMetrics(at=7), directory=directory, config={}, steps=12,
              checkpoint_every=5, val_every=4, resume=False, fresh=False, log_every=3)  # fmt: skip
    assert torch.load(directory / "checkpoint.pt", weights_only=True)["step"] == 5


def test_tensor_metrics_on_the_host_are_read_every_step(tmp_path: Path) -> None:
    directory = tmp_path / ".runs" / "prior-x"
    with hold_run(directory), pytest.raises(Diverged, match="diverged at step 7: loss is nan"):
        train(_TensorMetrics(at=7), directory=directory, config={}, steps=10,
              checkpoint_every=5, val_every=100, resume=False, fresh=False)  # fmt: skip


def test_resume_without_a_checkpoint_starts_the_run(tmp_path: Path) -> None:
    """A run killed before its first checkpoint: a script that always passes --resume
    (a requeued cluster job) trains it from the start."""
    assert _run(tmp_path / ".runs" / "prior-x", resume=True) == 4


def test_a_metrics_row_cut_by_a_kill_is_dropped(tmp_path: Path) -> None:
    directory = tmp_path / ".runs" / "prior-x"
    with hold_run(directory):
        train(TinyObjective(), directory=directory, config={}, steps=4, checkpoint_every=2,
              val_every=100, resume=False, fresh=False, log_every=1)  # fmt: skip
    metrics = directory / "metrics.csv"
    rows = read_metrics(metrics)
    assert [r[0] for r in rows] == [1, 2, 3, 4]
    # a kill in the middle of writing the row of step 3, after the checkpoint of step 2
    text = metrics.read_text()
    metrics.write_text(text[: text.index("3,loss")] + "3,lo")
    assert [r[0] for r in read_metrics(metrics)] == [1, 2]
    (directory / "checkpoint.pt").unlink()
    torch.save(  # the checkpoint a kill at step 3 leaves: step 2's
        {"step": 2, "config": {}, "modules": {"net": TinyObjective().net.state_dict()},
         "optimizers": {"net": TinyObjective().opt.state_dict()}, "rng": torch.get_rng_state()},
        directory / "checkpoint.pt",
    )  # fmt: skip
    with hold_run(directory):
        train(TinyObjective(), directory=directory, config={}, steps=4, checkpoint_every=2,
              val_every=100, resume=True, fresh=False, log_every=1)  # fmt: skip
    assert [r[0] for r in read_metrics(metrics)] == [1, 2, 3, 4]  # no gap, no repeat
    assert metrics.read_text().count("\n") == 5  # the header and four whole rows


def test_read_metrics_skips_a_cut_row(tmp_path: Path) -> None:
    path = tmp_path / "metrics.csv"
    path.write_text("step,name,value\r\n25,loss/prior,0.5\r\n50,loss/prior,0.4\r\n75,loss/pr")
    assert read_metrics(path) == [(25, "loss/prior", 0.5), (50, "loss/prior", 0.4)]


def test_a_damaged_checkpoint_is_named_not_a_traceback(tmp_path: Path) -> None:
    directory = tmp_path / ".runs" / "prior-x"
    directory.mkdir(parents=True)
    (directory / "checkpoint.pt").write_bytes(b"\x80\x02garbage")
    with pytest.raises(StoreError, match=r"checkpoint .* is damaged"):
        _run(directory, resume=True)


def test_run_names_are_checked_before_they_become_paths(tmp_path: Path) -> None:
    victim = tmp_path / "victim" / "x"
    victim.mkdir(parents=True)
    (victim / "precious").write_text("keep")
    store = Store(tmp_path / "store")
    for name in ("a/../../../victim/x", "../../../../victim/x", "..", ".hidden", "n" * 101):
        with pytest.raises(UsageError, match="invalid artifact name"):
            run_dir(store, "prior", name)
    assert (victim / "precious").read_text() == "keep"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_stop_signal_checkpoints_whole_steps_and_resumes_to_the_same_weights(
    tmp_path: Path, sig: signal.Signals
) -> None:
    def run(
        directory: Path, steps: int, *, resume: bool = False, stop_at: int = -1
    ) -> TinyObjective:
        torch.manual_seed(0)
        objective = TinyObjective()

        @contextmanager
        def display(description: str, total: int | None, unit: str) -> Iterator[Advance]:
            def advance(done: int, metrics: Mapping[str, float] | None = None) -> None:
                if done == stop_at:
                    os.kill(os.getpid(), sig)

            yield advance

        previous = progress.listen(display)
        try:
            with hold_run(directory):
                train(objective, directory=directory, config={}, steps=steps,
                      checkpoint_every=100, val_every=100, resume=resume, fresh=False)  # fmt: skip
        finally:
            progress.listen(previous)
        return objective

    before = signal.getsignal(sig)  # SIG_IGN for SIGINT where a shell started us in the background
    whole = run(tmp_path / ".runs" / "prior-whole", 6)
    cut = tmp_path / ".runs" / "prior-cut"
    with pytest.raises(Interrupted, match="interrupted at step 3 of 6"):
        run(cut, 6, stop_at=3)
    assert torch.load(cut / "checkpoint.pt", weights_only=True)["step"] == 3
    resumed = run(cut, 6, resume=True)
    assert torch.equal(resumed.net.weight, whole.net.weight)
    assert signal.getsignal(sig) == before  # the handler it found is put back


def test_bf16_runs_the_forward_passes_in_bfloat16_and_keeps_the_weights_in_float32() -> None:
    from didi_cli.train.loop import autocast, uses_bf16

    cpu = torch.device("cpu")
    assert not uses_bf16(cpu, "auto")  # auto: float32 on a CPU
    assert uses_bf16(cpu, "bf16") and not uses_bf16(cpu, "fp32")
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Conv1d(3, 8, 3, padding=1), torch.nn.GroupNorm(2, 8))
    x = torch.randn(4, 3, 16)
    with autocast(cpu, "bf16"):
        conv = net[0](x)
        loss = net(x).float().pow(2).mean()
    assert conv.dtype == torch.bfloat16
    loss.backward()
    assert all(p.dtype == torch.float32 and p.grad is not None for p in net.parameters())
    with autocast(cpu, "auto"):
        assert net[0](x).dtype == torch.float32


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # torch's own, while it compiles
def test_a_compiled_forward_computes_what_the_module_does_with_the_same_weights() -> None:
    from didi_cli.train.loop import compile_forward

    torch.manual_seed(0)
    plain = torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.Mish(), torch.nn.Linear(8, 1))
    compiled = torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.Mish(), torch.nn.Linear(8, 1))
    compiled.load_state_dict(plain.state_dict())
    compile_forward(compiled)
    assert compiled.state_dict().keys() == plain.state_dict().keys()  # saved as before
    x = torch.randn(5, 3)
    for net in (plain, compiled):
        net(x).pow(2).sum().backward()
    torch.testing.assert_close(compiled(x), plain(x))
    for a, b in zip(compiled.parameters(), plain.parameters(), strict=True):
        torch.testing.assert_close(a.grad, b.grad)
