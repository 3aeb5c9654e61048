"""The whole chain with tiny models: fetch -> train-prior -> train-skills -> evaluate -> API."""

from __future__ import annotations

import fcntl
import math
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

import didi_cli
from conftest import Result
from didi_cli.skills.planner import DiffuserPlanner
from didi_cli.store import Store
from didi_cli.train.loop import read_metrics
from helpers import SMALL_RUN, TINY_SKILLS, sets

Didi = Callable[..., Result]


def test_chain_through_pipes_and_python_api(
    didi: Didi, store: Path, prior: str, tmp_path: Path
) -> None:
    assert prior == "prior/push-t-mix@v1"
    skills = didi(
        "train-skills", "--prior", prior, "--skills", "3", "--steps", "6", "--json", *TINY_SKILLS
    )
    assert skills.code == 0, skills.stderr
    out = tmp_path / "out.h5"
    ev = didi(
        "evaluate",
        "-",
        "--samples",
        "4",
        "--episodes",
        "1",
        "--set",
        "max_steps=8",
        "--rollouts",
        "--export",
        str(out),
        "--json",
        stdin=skills.stdout,
    )
    assert ev.code == 0, ev.stderr
    report = ev.json()
    for key in (
        "diversity",
        "multimodality",
        "discriminability",
        "in_distribution_ratio",
        "in_distribution_ratio_actions",
        "rollout_in_distribution_ratio",  # the episodes' first H = 8 steps, as executed
        "success_rate",
    ):
        assert key in report["metrics"]
    assert Path(str(report["figure"])).stat().st_size > 1000
    assert Path(str(report["closed_loop_figure"])).stat().st_size > 1000
    for key in ("max_reward_mean", "success_low", "success_high", "stalled_share"):
        assert key in report["metrics"]
    # one episode of 8 steps holds no 32-step window: said, not scored
    assert "executed_discriminability" not in report["metrics"]
    assert report["notes"]["executed_discriminability"].startswith("skipped")
    with h5py.File(out) as f:
        assert f["observations"].shape == (3, 4, 8, 5) and f["actions"].shape == (3, 4, 8, 2)
        assert f.attrs["skill_encoding"] == "one-hot"
        assert "rollouts/skill_0/observations" in f
        exported = f["actions"][1, 0]
        start = f["start_states"][0]
    lib = didi_cli.load_skills("skills/push-t-mix", store=store)
    assert lib.num_skills == 3
    np.testing.assert_allclose(lib.act(start, skill=1), exported[0], rtol=1e-5, atol=1e-4)
    assert lib.act(np.stack([start, start]), skill=np.eye(3)[2]).shape == (2, 2)
    plan = lib.plan(start, skill=0)
    assert plan.shape == (8, 7)
    # raw units, and the first state of the plan is the given state
    np.testing.assert_allclose(plan[0, :5], start, rtol=1e-5, atol=1e-3)
    # the plan carries the executed actions: act is its first, the executor's by default
    np.testing.assert_allclose(lib.act(start, skill=0), plan[0, 5:], rtol=1e-5, atol=1e-4)
    assert isinstance(lib, didi_cli.Skills) and lib.executor is not None
    # closed loop executes each plan whole unless told otherwise, and the record says so
    assert lib.execute == lib.horizon == 8
    assert Store(store).resolve("skills/push-t-mix").manifest.config["execute"] == 8
    assert not np.allclose(lib.act(start, skill=0), _own_first_action(lib, start))


def _own_first_action(lib: didi_cli.Skills, start: np.ndarray) -> np.ndarray:
    """The policy's own first action for skill 0, unnormalised (no executor)."""
    import torch

    with torch.no_grad():
        state = lib.policy.normalize_state(torch.as_tensor(start[None]))
        segment = lib.policy(state, torch.eye(lib.num_skills)[:1])
        return lib.policy.normalizer.unnormalize(segment)[0, 0, 5:].numpy()


def test_act_by_plan_executes_the_plans_own_actions(didi: Didi, store: Path, prior: str) -> None:
    args = ("train-skills", "--prior", prior, "--steps", "2", "--json", *TINY_SKILLS)
    trained = didi(*args, "--set", "act_by=plan")
    assert trained.code == 0, trained.stderr
    artifact = Store(store).resolve(trained.json()["artifact"])
    assert not artifact.has_file("inverse_dynamics.pt")
    lib = didi_cli.load_skills(artifact.ref, store=store)
    assert isinstance(lib, didi_cli.Skills) and lib.executor is None
    start = np.array([100.0, 200.0, 300.0, 250.0, 1.0], dtype=np.float32)
    own = _own_first_action(lib, start)
    np.testing.assert_allclose(lib.act(start, skill=0), own, rtol=1e-5, atol=1e-4)


def test_bf16_training_runs_and_is_recorded(didi: Didi, store: Path, prior: str) -> None:
    args = ("train-skills", "--prior", prior, "--steps", "2", "--json", *TINY_SKILLS)
    trained = didi(*args, "--set", "precision=bf16", "--name", "bf16")
    assert trained.code == 0, trained.stderr
    manifest = Store(store).resolve(trained.json()["artifact"]).manifest
    assert manifest.config["precision"] == "bf16"
    losses = [v for k, v in trained.json()["metrics"].items() if k.startswith("loss/")]
    assert losses and all(math.isfinite(v) for v in losses)
    bad = didi(*args, "--set", "precision=fp16")
    assert bad.code == 2 and "precision" in bad.stderr


@pytest.mark.parametrize(("method", "skills"), [("kmeans-di", 3), ("single", 1)])
def test_baselines_publish_skills_that_evaluate_like_didi(
    didi: Didi, store: Path, prior: str, method: str, skills: int
) -> None:
    trained = didi(
        "train-skills",
        "--prior",
        prior,
        "--skills",
        "3",
        "--steps",
        "6",
        "--json",
        "--set",
        f"method={method}",
        *TINY_SKILLS,
    )
    assert trained.code == 0, trained.stderr
    ref = trained.json()["artifact"]
    assert ref == f"skills/push-t-mix-{method}@v1"
    metrics = read_metrics(Store(store).resolve(ref).file("metrics.csv"))
    assert {name for _, name, _ in metrics} >= {"loss/imitation", "val/imitation"}
    ev = didi("evaluate", ref, "--samples", "4", "--episodes", "0", "--json")
    assert ev.code == 0, ev.stderr
    assert ev.json()["metrics"]["skills"] == skills
    lib = didi_cli.load_skills(ref, store=store)
    assert lib.num_skills == skills


def test_an_imitation_plans_over_its_own_horizon_and_publishes_its_average(
    didi: Didi, store: Path, prior: str
) -> None:
    # the shipped imitation config, made tiny
    tiny = sets("modes=2", "mixture_hidden=16", "execute=2", *SMALL_RUN)
    args = ("train-skills", "--prior", prior, "--steps", "4", "--json", "--config", "imitation")
    trained = didi(*args, *tiny, "--set", "horizon=4")
    assert trained.code == 0, trained.stderr
    artifact = Store(store).resolve(trained.json()["artifact"])
    assert artifact.manifest.config["method"] == "single"
    assert artifact.manifest.config["horizon"] == 4  # the prior's is 8
    assert artifact.manifest.config["ema_decay"] == 0.999
    lib = didi_cli.load_skills(artifact.ref, store=store)
    assert lib.plan(np.array([100.0, 200.0, 300.0, 250.0, 1.0]), skill=0).shape == (4, 7)
    ev = didi("evaluate", artifact.ref, "--samples", "4", "--episodes", "1", "--json")
    assert ev.code == 0, ev.stderr
    # DIDI distils the prior's segments: their length is the prior's
    refused = didi("train-skills", "--prior", prior, *TINY_SKILLS, "--set", "horizon=4")
    assert refused.code == 2 and "horizon" in refused.stderr and "didi" in refused.stderr
    late = didi(*args, *tiny, "--set", "execute=6", "--set", "horizon=4", "--name", "late")
    assert late.code == 2 and "execute (6) exceeds" in late.stderr


@pytest.mark.parametrize("method", ["vae-di", "vae-di-fixed"])
def test_vae_baselines_distil_a_vae_prior(didi: Didi, store: Path, prior: str, method: str) -> None:
    vae = didi(
        "train-prior",
        "--dataset",
        "dataset/push-t-mix",
        "--steps",
        "10",
        "--json",
        *sets("model=vae", "horizon=8", "latent_dim=4", "vae_hidden=32", *SMALL_RUN),
    )
    assert vae.code == 0, vae.stderr
    assert vae.json()["artifact"] == "prior/push-t-mix-vae@v1"
    args = ("train-skills", "--steps", "6", "--json", "--set", f"method={method}", *TINY_SKILLS)
    wrong = didi(*args, "--prior", prior)
    assert wrong.code == 2 and "distils a vae prior" in wrong.stderr
    trained = didi(*args, "--prior", "prior/push-t-mix-vae")
    assert trained.code == 0, trained.stderr
    assert trained.json()["artifact"] == f"skills/push-t-mix-vae-{method}@v1"
    assert "loss/prior_reg" in trained.json()["metrics"]
    ev = didi("evaluate", "-", "--samples", "4", "--episodes", "0", "--json", stdin=trained.stdout)
    assert ev.code == 0, ev.stderr
    reverse = didi("train-skills", "--prior", "prior/push-t-mix-vae", "--steps", "1", *TINY_SKILLS)
    assert reverse.code == 2 and "distils a diffusion prior" in reverse.stderr


def test_diffuser_plans_toward_a_didi_artifacts_skills(didi: Didi, store: Path, prior: str) -> None:
    guide = didi("train-skills", "--prior", prior, "--skills", "3", "--steps", "4", *TINY_SKILLS)
    assert guide.code == 0, guide.stderr
    args = ("train-skills", "--prior", prior, "--json", "--set", "method=diffuser")
    unguided = didi(*args)
    assert unguided.code == 2 and "--set guide=skills/NAME" in unguided.stderr
    planner_sets = sets("guide=skills/push-t-mix", "planner.plans=2", "planner.steps=3")
    trained = didi(*args, *planner_sets)
    assert trained.code == 0, trained.stderr
    ref = trained.json()["artifact"]
    assert ref == "skills/push-t-mix-diffuser@v1"
    artifact = Store(store).resolve(ref)
    assert {p.role for p in artifact.manifest.parents} == {"prior", "guide", "dataset"}
    lib = didi_cli.load_skills(ref, store=store)
    assert isinstance(lib, DiffuserPlanner) and lib.num_skills == 3
    assert lib.config.plans == 2
    start = np.array([100.0, 200.0, 300.0, 250.0, 1.0], dtype=np.float32)
    assert lib.act(start, 1).shape == (2,)
    # it executes as its guide's skills do: through the guide's inverse-dynamics executor
    assert artifact.manifest.config["act_by"] == "inverse-dynamics"
    assert artifact.has_file("inverse_dynamics.pt") and lib.executor is not None
    ev = didi("evaluate", ref, "--samples", "3", "--episodes", "1", "--json")
    assert ev.code == 0, ev.stderr
    out = ev.json()
    assert out["metrics"]["skills"] == 3 and "success_rate" not in out["metrics"]
    again = didi("evaluate", ref, "--samples", "3", "--episodes", "1", "--json").json()
    assert again["metrics"] == out["metrics"]  # the planner's noise is seeded
    assert "planner_episodes" in out["notes"]["rollouts"]


def test_several_skills_give_one_comparison_table(didi: Didi, store: Path, prior: str) -> None:
    refs = []
    for method, seed in (("didi", 0), ("didi", 1), ("kmeans-di", 0)):
        trained = didi(
            "train-skills",
            "--prior",
            prior,
            "--steps",
            "4",
            "--seed",
            str(seed),
            "--name",
            f"{method}-{seed}",
            "--json",
            "--set",
            f"method={method}",
            *TINY_SKILLS,
        )
        assert trained.code == 0, trained.stderr
        refs.append(trained.json()["artifact"])
    ev = didi("evaluate", *refs, "--samples", "4", "--episodes", "0", "--json")
    assert ev.code == 0, ev.stderr
    out = ev.json()
    assert out["artifact"] == "comparison/push-t-mix@v1"
    groups = {g["method"]: g for g in out["groups"]}
    assert set(groups) == {"didi", "kmeans-di"} and len(groups["didi"]["runs"]) == 2
    # the group's numbers are the mean and spread of its runs' own evaluations
    runs = [
        Store(store).resolve(ref).manifest.metrics["diversity"] for ref in out["evaluations"][:2]
    ]
    assert out["metrics"]["push-t-mix/didi/diversity"] == pytest.approx(np.mean(runs), abs=1e-5)
    assert out["metrics"]["push-t-mix/didi/diversity_std"] == pytest.approx(
        np.std(runs, ddof=1), abs=1e-5
    )
    assert out["metrics"]["push-t-mix/kmeans-di/diversity_std"] == 0.0
    assert Path(out["figure"]).stat().st_size > 1000
    grid = Store(store).resolve(out["artifact"]).path / "skills-push-t-mix.png"
    assert grid.stat().st_size > 1000  # a row per method, a column per skill
    refused = didi("evaluate", *refs[:2], "--export", str(store / "x.h5"))
    assert refused.code == 2 and "--export" in refused.stderr


def test_interrupted_run_resumes_to_the_same_weights(
    didi: Didi, store: Path, prior: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    from didi_cli.train import loop

    def train_skills(name: str, *extra: str) -> Result:
        args = ("--prior", prior, "--name", name, "--steps", "10", "--seed", "3")
        # a warm-up longer than the cut and a falling rate: the resumed run must carry on
        # both schedules, not restart them
        warm = ("--set", "prior_warmup=9", "--set", "lr_schedule=cosine")
        return didi("train-skills", *args, *warm, *extra, *TINY_SKILLS)

    full = train_skills("full")
    assert full.code == 0, full.stderr
    calls = {"n": 0}
    original = loop.train

    def killed_at_7(objective: object, **kwargs: object) -> object:
        step = objective.step  # type: ignore[attr-defined]

        def step_then_maybe_die(t: int) -> dict[str, float]:
            calls["n"] += 1
            if calls["n"] == 8:
                raise KeyboardInterrupt
            return step(t)  # type: ignore[no-any-return]

        objective.step = step_then_maybe_die  # type: ignore[attr-defined]
        return original(objective, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr("didi_cli.train.didi.train", killed_at_7)
    cut = train_skills("cut")
    assert cut.code == 130 and "--resume" in cut.stderr
    assert Store(store).versions("skills", "cut") == []  # nothing published
    monkeypatch.setattr("didi_cli.train.didi.train", original)
    again = train_skills("cut")
    assert again.code == 2 and "--resume" in again.stderr  # refuses to silently restart
    resumed = train_skills("cut", "--resume")
    assert resumed.code == 0, resumed.stderr
    st = Store(store)
    a = torch.load(st.resolve("skills/full").file("policy.pt"), weights_only=True)
    b = torch.load(st.resolve("skills/cut").file("policy.pt"), weights_only=True)
    for key in a:
        assert torch.equal(a[key], b[key]), key
    curve_full = read_metrics(st.resolve("skills/full").file("metrics.csv"))
    curve_cut = read_metrics(st.resolve("skills/cut").file("metrics.csv"))
    assert curve_full == curve_cut  # the curve continues, neither restarts nor repeats
    assert st.resolve("skills/cut").manifest.metrics["steps"] == 10


def test_a_run_stays_held_until_it_is_published(
    didi: Didi, store: Path, prior: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    from didi_cli.train import didi as didi_training
    from didi_cli.train.loop import lock_file

    lock = lock_file(store / ".runs" / "skills-held")
    seen: dict[str, bool] = {}
    original = didi_training.publish

    def publish_while_probing(*args: object, **kwargs: object) -> object:
        with lock.open("a+") as probe:  # another process's view of the lock
            try:
                fcntl.flock(probe, fcntl.LOCK_EX | fcntl.LOCK_NB)
                seen["held"] = False
                fcntl.flock(probe, fcntl.LOCK_UN)
            except BlockingIOError:
                seen["held"] = True
        return original(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(didi_training, "publish", publish_while_probing)
    args = ("train-skills", "--prior", prior, "--name", "held", "--steps", "2", *TINY_SKILLS)
    assert didi(*args).code == 0
    assert seen == {"held": True}  # the inverse-dynamics fit and the publish are inside it
    with lock.open("a+") as other:
        fcntl.flock(other, fcntl.LOCK_EX | fcntl.LOCK_NB)
        refused = didi(*args, "--fresh")
        fcntl.flock(other, fcntl.LOCK_UN)
    assert refused.code == 2 and "another didi process" in refused.stderr
    assert len(Store(store).versions("skills", "held")) == 1  # nothing more published


def test_reward_term_trains_a_reward_model(didi: Didi, store: Path, prior: str) -> None:
    result = didi(
        "train-skills",
        "--prior",
        prior,
        "--name",
        "rewarded",
        "--steps",
        "4",
        "--json",
        "--set",
        "reward_weight=1.0",
        *TINY_SKILLS,
    )
    assert result.code == 0, result.stderr
    metrics = result.json()["metrics"]
    assert "objective/reward" in metrics and "val/reward" in metrics
    # fitted before training: a number that says how well R(tau) predicts held-out rewards
    assert math.isfinite(metrics["reward_model/heldout_r2"])
    assert "reward.pt" in Store(store).resolve("skills/rewarded").manifest.files


def test_bad_inputs_to_training(didi: Didi, store: Path, prior: str) -> None:
    wrong_kind = didi("train-skills", "--prior", "dataset/push-t-mix", "--steps", "1")
    assert wrong_kind.code == 2 and "not a prior" in wrong_kind.stderr
    missing = didi("train-prior", "--dataset", "dataset/nope", "--steps", "1")
    assert missing.code == 6 and "no artifact dataset/nope" in missing.stderr
    bad_key = didi("train-prior", "--dataset", "dataset/push-t-mix", "--set", "horizn=8")
    assert bad_key.code == 2 and "unknown config key 'horizn'" in bad_key.stderr
    too_long = didi(
        "train-prior",
        "--dataset",
        "dataset/push-t-mix",
        "--set",
        "horizon=4096",
        "--set",
        "dim_mults=[1]",
        "--steps",
        "1",
    )
    assert too_long.code == 3 and "horizon" in too_long.stderr
    no_gpu = didi(
        "train-prior", "--dataset", "dataset/push-t-mix", "--device", "cuda", "--steps", "1"
    )
    if not torch.cuda.is_available():
        assert no_gpu.code == 2 and "no CUDA device" in no_gpu.stderr
    assert Store(store).versions("prior", "push-t-mix") == [1]
