"""Data-parallel training (gloo, 2 processes on CPU): one model trained by two ranks
like one process trains it, one voice, one artifact, resume across world sizes.

The ranks draw their halves of each global batch from streams of their own, so a
2-process run is a different sample of the same training as a 1-process run, not the
same numbers: their validation curves (EMA weights on fixed validation segments) agree
within ``CURVE_TOLERANCE`` relative at every validation step (measured: under 2% after
40 steps). What is exact is tested exactly: the averaged gradient is the gradient of the
global batch, every rank ends with the same weights as rank 0, a 2-process run stopped
and resumed with 2 processes publishes bit-identical weights, the bank shards gather to
what one process draws.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import torch

from didi_cli import config as cfg
from didi_cli.errors import UsageError
from didi_cli.models.diffusion import PriorConfig
from didi_cli.skills.load import MODEL_FILE
from didi_cli.store import Store
from didi_cli.train import distributed
from didi_cli.train.loop import Interrupted, resolve_device
from didi_cli.train.prior import PriorObjective, train_prior
from helpers import TINY_PRIOR, TINY_SKILLS

CURVE_TOLERANCE = 0.03  # relative, on val/prior_loss at every validation step
STEPS = 30
TINY = tuple(TINY_PRIOR[1::2])  # the key=value pairs of the --set options


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _prior_config(steps: int) -> PriorConfig:
    return cfg.resolve(PriorConfig, config_file=None, sets=TINY, overrides={"steps": steps})


def _rank(
    rank: int, world: int, port: int, root: str, name: str, steps: int, stop_at: int,
    resume: bool, out: str,
) -> None:  # fmt: skip
    """One rank of a train_prior run (spawned); its outcome goes to out/<rank>.json."""
    os.environ.update(
        RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank),
        LOCAL_WORLD_SIZE=str(world), MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port),
    )  # fmt: skip
    torch.set_num_threads(1)
    step = PriorObjective.step

    def stopping_step(self: PriorObjective, t: int) -> dict[str, float]:
        if t + 1 == stop_at:  # as scancel would: SIGTERM to every rank, mid-step
            os.kill(os.getpid(), signal.SIGTERM)
        return step(self, t)

    PriorObjective.step = stopping_step  # type: ignore[method-assign]
    store = Store(Path(root))
    outcome: dict[str, Any] = {}
    # one group for the run and the checks after it, as the CLI holds it
    with distributed.joined(torch.device("cpu")):
        try:
            artifact = train_prior(
                store, store.resolve("dataset/push-t-mix"), _prior_config(steps), name=name,
                device="cpu", resume=resume,
            )  # fmt: skip
            outcome["ref"] = artifact.ref
        except Interrupted:
            outcome["interrupted"] = True
        if stop_at == 0 and not resume:  # the exact pieces
            outcome["gradient_error"] = _gradient_error()
            outcome["bank"] = _shards().tolist()
    Path(out, f"{rank}.json").write_text(json.dumps(outcome))


def _gradient_error() -> float:
    """|averaged gradient - the global batch's|, each rank holding its rows of the batch."""
    torch.manual_seed(0)
    net = torch.nn.Linear(3, 2)
    x, y = torch.randn(5, 3), torch.randn(5, 2)
    full = torch.autograd.grad(((net(x) - y) ** 2).mean(), list(net.parameters()))
    rows, share = distributed.shard(5)  # 3 rows and 2: uneven shards
    mine = slice(0, 3) if distributed.world().rank == 0 else slice(3, 5)
    assert rows == mine.stop - mine.start
    opt = torch.optim.SGD(net.parameters(), lr=0.0)
    handle = distributed.average_gradients(opt, share)
    ((net(x[mine]) - y[mine]) ** 2).mean().backward()
    opt.step()
    handle.remove()
    return max(float((p.grad - g).abs().max()) for p, g in zip(net.parameters(), full, strict=True))  # type: ignore[operator]


def _shards() -> torch.Tensor:
    rows = torch.arange(10, dtype=torch.float32)[:, None]
    return distributed.sample_in_shards(lambda r: r + torch.rand(len(r), 1), rows, seed=3, chunk=3)


def _spawn(
    root: Path, name: str, steps: int, *, stop_at: int = 0, resume: bool = False
) -> dict[int, Any]:
    """Runs ``_rank`` in 2 processes (this file as a script: pytest's importlib mode
    leaves no module name a spawned child could import); their outcomes by rank."""
    out = root.parent / f"out-{name}-{steps}-{stop_at}-{resume}"
    out.mkdir()
    port = _free_port()
    tests = str(Path(__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([tests, os.environ.get("PYTHONPATH", "")])}
    procs = []
    for rank in (0, 1):
        args = [rank, 2, port, str(root), name, steps, stop_at, resume, str(out)]
        procs.append(subprocess.Popen([sys.executable, __file__, json.dumps(args)], env=env))
    codes = [p.wait(timeout=90) for p in procs]
    assert codes == [0, 0]
    return {r: json.loads((out / f"{r}.json").read_text()) for r in (0, 1)}


def _val_curve(root: Path, name: str) -> list[tuple[int, float]]:
    with (root / "prior" / name / "v1" / "metrics.csv").open() as f:
        return [
            (int(r["step"]), float(r["value"]))
            for r in csv.DictReader(f)
            if r["name"] == "val/prior_loss"
        ]


def _weights(root: Path, name: str) -> dict[str, torch.Tensor]:
    state: dict[str, torch.Tensor] = torch.load(
        root / "prior" / name / "v1" / MODEL_FILE, weights_only=True
    )
    return state


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A store with dataset/push-t-mix, prior/one (1 process) and prior/two (2 processes),
    the same settings, STEPS steps."""
    from conftest import run_cli

    root = tmp_path_factory.mktemp("ddp") / "store"
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("DIDI_STORE", str(root))
        assert run_cli("fetch-data", "push-t-mix", "--set", "episodes=8").code == 0
    store = Store(root)
    train_prior(
        store, store.resolve("dataset/push-t-mix"), _prior_config(STEPS), name="one", device="cpu"
    )
    outcome = _spawn(root, "two", STEPS)
    assert outcome[0]["ref"] == outcome[1]["ref"] == "prior/two@v1"
    (root / "outcome.json").write_text(json.dumps(outcome))
    return root


def test_two_processes_train_the_model_one_process_trains(runs: Path) -> None:
    one, two = _val_curve(runs, "one"), _val_curve(runs, "two")
    assert [s for s, _ in one] == [s for s, _ in two] == list(range(5, STEPS + 1, 5))
    for (_, a), (_, b) in zip(one, two, strict=True):
        assert abs(a - b) / a < CURVE_TOLERANCE
    assert two[-1][1] < two[0][1]  # it learns
    # the same initial weights, trained on different samples: close, not equal
    w1, w2 = _weights(runs, "one"), _weights(runs, "two")
    drift = sum(float((w1[k] - w2[k]).norm()) for k in w1) / sum(float(w1[k].norm()) for k in w1)
    assert 0 < drift < 0.05
    assert Store(runs).versions("prior", "two") == [1]  # published once, by rank 0
    assert not (runs / ".runs" / "prior-two").exists()


def test_the_exact_pieces(runs: Path) -> None:
    outcome = json.loads((runs / "outcome.json").read_text())
    for rank in ("0", "1"):
        assert outcome[rank]["gradient_error"] < 1e-6
        assert outcome[rank]["bank"] == outcome["0"]["bank"]
    # one process draws the same bank
    assert torch.tensor(outcome["0"]["bank"]).allclose(_shards(), rtol=0, atol=0)


def _interrupted(runs: Path, tmp: Path, name: str, world: int) -> Path:
    """A copy of the store with the run ``name`` stopped by SIGTERM at step 10."""
    root = tmp / f"{name}-{world}" / "store"
    shutil.copytree(runs / "dataset", root / "dataset")
    if world == 2:
        outcome = _spawn(root, name, STEPS, stop_at=10)
        assert outcome[0] == outcome[1] == {"interrupted": True}
    else:
        step = PriorObjective.step

        def stopping_step(self: PriorObjective, t: int) -> dict[str, float]:
            if t + 1 == 10:
                os.kill(os.getpid(), signal.SIGTERM)
            return step(self, t)

        with pytest.MonkeyPatch.context() as patch, pytest.raises(Interrupted):
            patch.setattr(PriorObjective, "step", stopping_step)
            store = Store(root)
            train_prior(
                store,
                store.resolve("dataset/push-t-mix"),
                _prior_config(STEPS),
                name=name,
                device="cpu",
            )
    assert (root / ".runs" / f"prior-{name}" / "checkpoint.pt").exists()
    return root


def _steps_logged(root: Path, name: str) -> list[int]:
    with (root / "prior" / name / "v1" / "metrics.csv").open() as f:
        return [int(r["step"]) for r in csv.DictReader(f) if r["name"] == "val/prior_loss"]


def test_a_two_process_checkpoint_resumes_in_two_processes_exactly_and_in_one(
    runs: Path, tmp_path: Path
) -> None:
    root = _interrupted(runs, tmp_path, "two", 2)
    again = tmp_path / "again" / "store"
    shutil.copytree(root, again)
    # 2 -> 2: every rank's stream was saved: bit-identical to the run never stopped
    outcome = _spawn(again, "two", STEPS, resume=True)
    assert outcome[0]["ref"] == "prior/two@v1"
    reference = _weights(runs, "two")
    resumed = _weights(again, "two")
    assert all(torch.equal(reference[k], resumed[k]) for k in reference)
    # 2 -> 1: rank 0's stream goes on, drawing the whole batch
    store = Store(root)
    artifact = train_prior(
        store,
        store.resolve("dataset/push-t-mix"),
        _prior_config(STEPS),
        name="two",
        device="cpu",
        resume=True,
    )
    assert artifact.manifest.info["resumed_from_step"] == 10
    assert _steps_logged(root, "two") == list(range(5, STEPS + 1, 5))
    for (_, a), (_, b) in zip(_val_curve(runs, "one"), _val_curve(root, "two"), strict=True):
        assert abs(a - b) / a < CURVE_TOLERANCE


def test_a_one_process_checkpoint_resumes_in_two(runs: Path, tmp_path: Path) -> None:
    root = _interrupted(runs, tmp_path, "one", 1)
    outcome = _spawn(root, "one", STEPS, resume=True)
    assert outcome[0]["ref"] == outcome[1]["ref"] == "prior/one@v1"
    info = Store(root).resolve("prior/one").manifest.info
    assert info["resumed_from_step"] == 10
    assert _steps_logged(root, "one") == list(range(5, STEPS + 1, 5))
    # the first 10 steps are the one-process run's own
    assert _val_curve(root, "one")[:2] == _val_curve(runs, "one")[:2]
    for (_, a), (_, b) in zip(_val_curve(runs, "one"), _val_curve(root, "one"), strict=True):
        assert abs(a - b) / a < CURVE_TOLERANCE


def _cli(*args: str, env: dict[str, str], launcher: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*launcher, *args], capture_output=True, text=True, env=env, timeout=120, check=False
    )


def test_torchrun_and_nproc_print_one_json_object(runs: Path, tmp_path: Path) -> None:
    root = tmp_path / "store"
    shutil.copytree(runs / "dataset", root / "dataset")
    shutil.copytree(runs / "prior" / "one", root / "prior" / "one")
    env = {**os.environ, "DIDI_STORE": str(root), "DIDI_THREADS": "1"}
    torchrun = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node=2",
        "-m",
        "didi_cli",
    ]
    # train-skills under torchrun: rank 1 prints nothing; one artifact
    skills = _cli(
        "train-skills",
        "--prior",
        "prior/one",
        "--skills",
        "2",
        "--steps",
        "6",
        *TINY_SKILLS,
        "--json",
        env=env,
        launcher=torchrun,
    )
    assert skills.returncode == 0, skills.stderr
    lines = [ln for ln in skills.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1 and json.loads(lines[0])["artifact"] == "skills/one@v1"
    assert Store(root).versions("skills", "one") == [1]
    # --nproc launches the same; an error is rank 0's one line and its exit code, the
    # input read once from a pipe
    piped = json.dumps({"artifact": "dataset/push-t-mix@v1"})
    didi = [sys.executable, "-m", "didi_cli"]
    piped = subprocess.run(
        [*didi, "train-prior", "--nproc", "2", "--dataset", "-", "--name", "one",
         "--steps", "4", *TINY_PRIOR, "--json"],
        input=piped, capture_output=True, text=True, env=env, timeout=120, check=False,
    )  # fmt: skip
    assert piped.returncode == 0, piped.stderr  # prior/one was published: trains v2
    assert json.loads(piped.stdout)["artifact"] == "prior/one@v2"
    bad = _cli(
        "train-prior",
        "--nproc",
        "2",
        "--dataset",
        "dataset/nothing",
        "--json",
        env=env,
        launcher=didi,
    )
    assert bad.returncode == 6, bad.stderr
    assert len(bad.stdout.splitlines()) == 1 and json.loads(bad.stdout)["error"]["code"] == 6
    assert bad.stderr.count("error:") == 1


def test_devices() -> None:
    assert resolve_device("cpu") == torch.device("cpu")
    if not torch.cuda.is_available():
        for device in ("cuda", "cuda:1"):
            with pytest.raises(UsageError, match="no CUDA device"):
                resolve_device(device)
    if not torch.backends.mps.is_available():
        with pytest.raises(UsageError, match="MPS is not available"):
            resolve_device("mps")
    for device in ("gpu", "cuda:x", "cuda:"):
        with pytest.raises(UsageError, match=r"unknown device|no CUDA"):
            resolve_device(device)


def test_batch_smaller_than_the_world_is_piped(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(distributed, "world", lambda: distributed.World(0, 4, 0))
    with pytest.raises(UsageError, match="smaller than the 4 processes"):
        distributed.shard(3)
    assert distributed.shard(6) == (2, 2 / 6)


def test_a_rank_leaves_at_once_with_its_output_flushed() -> None:
    code = (
        "import atexit, os; os.environ['WORLD_SIZE'] = '2'\n"
        "from didi_cli.train import distributed\n"
        "atexit.register(print, 'teardown ran')\n"
        "print('done', end='')\n"
        "distributed.leave(3)"
    )
    ran = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert (ran.returncode, ran.stdout) == (3, "done")  # flushed, and no teardown after it


def test_child_arguments() -> None:
    argv = ["train-prior", "--nproc", "2", "--dataset", "-", "--nproc=3", "--json"]
    assert distributed._child_args(argv, {"--dataset": "dataset/x@v1"}) == [
        "train-prior", "--dataset", "dataset/x@v1", "--json",
    ]  # fmt: skip
    assert distributed._child_args(["--prior=-"], {"--prior": "prior/p"}) == ["--prior=prior/p"]


if __name__ == "__main__":
    _rank(*json.loads(sys.argv[1]))
    distributed.leave(0)  # as the CLI's ranks leave
