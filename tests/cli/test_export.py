"""didi export on the session's tiny trained skills, end to end through the CLI."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import didi_cli
from conftest import Result, copy_trained

Didi = Callable[..., Result]


@pytest.fixture
def skills(trained: Path, store: Path) -> str:
    copy_trained(trained, store, ("dataset", "prior", "skills"))
    return "skills/push-t-mix"


def _observations(skills: didi_cli.Skills, batch: int) -> np.ndarray:
    low = skills.policy.normalizer.low[: skills.obs_dim].numpy()
    high = skills.policy.normalizer.high[: skills.obs_dim].numpy()
    return np.random.default_rng(batch).uniform(low, high, (batch, skills.obs_dim)).astype("f4")


def test_an_export_from_a_pipe_acts_as_the_skills(
    didi: Didi, store: Path, skills: str, tmp_path: Path
) -> None:
    import torch

    shown = didi("show", skills, "--json")
    out = didi("export", "-", "--format", "torchscript", "--out", str(tmp_path / "ts"),
               "--json", stdin=shown.stdout)  # fmt: skip
    assert out.code == 0, out.stderr
    report = out.json()
    assert report["artifact"] is None and report["source"] == "skills/push-t-mix@v1"
    assert sorted(Path(f).name for f in report["files"]) == [  # type: ignore[union-attr]
        "README.md", "config.json", "model.pt",
    ]  # fmt: skip
    assert report["metrics"]["check/max_abs_diff"] <= 1e-3  # type: ignore[index]
    config = json.loads((tmp_path / "ts" / "config.json").read_text())
    assert config["env_id"] == "didi/PushT-v0" and config["num_skills"] == 3
    assert len(config["action_low"]) == config["act_dim"] == 2
    loaded = didi_cli.load_skills(skills, store=store)
    assert isinstance(loaded, didi_cli.Skills)
    with pytest.warns(DeprecationWarning):  # TorchScript, in torch 2.13; it still loads
        traced = torch.jit.load(str(tmp_path / "ts" / "model.pt"))
    for batch in (1, 5):
        obs = _observations(loaded, batch)
        z = np.eye(3, dtype=np.float32)[np.arange(batch) % 3]
        actions = traced(torch.as_tensor(obs), torch.as_tensor(z)).numpy()
        # pixels: 1e-3 of one is float32 noise on positions in the hundreds
        np.testing.assert_allclose(actions, loaded.act(obs, z), rtol=0, atol=1e-3)


def test_export_to_the_hub_says_where_and_writes_nothing_locally(
    didi: Didi, store: Path, skills: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("safetensors")
    huggingface_hub = pytest.importorskip("huggingface_hub")
    pushed: dict[str, list[str]] = {}

    def upload_folder(self: object, *, repo_id: str, folder_path: str, **kwargs: object) -> None:
        pushed[repo_id] = sorted(p.name for p in Path(folder_path).iterdir())

    monkeypatch.setattr(huggingface_hub.HfApi, "create_repo", lambda self, repo_id, **kw: repo_id)
    monkeypatch.setattr(huggingface_hub.HfApi, "upload_folder", upload_folder)
    monkeypatch.chdir(tmp_path)
    out = didi("export", skills, "--hub-repo", "someone/push-skills", "--json")
    assert out.code == 0, out.stderr
    report = out.json()
    assert report["hub"] == "someone/push-skills" and report["out"] is None
    assert pushed == {"someone/push-skills": ["README.md", "config.json", "model.safetensors"]}
    assert list(tmp_path.iterdir()) == [store]


def test_export_prints_what_it_wrote(didi: Didi, skills: str, tmp_path: Path) -> None:
    pytest.importorskip("safetensors")
    out = didi("export", skills, "--out", str(tmp_path / "st"))
    assert out.code == 0, out.stderr
    assert "model.safetensors" in out.stdout and "checked at batch sizes 1, 5" in out.stdout
    assert isinstance(didi_cli.load_skills(str(tmp_path / "st")), didi_cli.Skills)


@pytest.mark.parametrize(
    ("args", "code", "message"),
    [
        (["--format", "pickle"], 2, "use one of: safetensors, torchscript, onnx"),
        (["--format", "onnx", "--hub-repo", "a/b"], 2, "pushes the safetensors export"),
        (["--hub-repo", "not a repo"], 2, "not a Hub repository id"),
        ([], 2, "nowhere to export to"),
    ],
)
def test_bad_options_fail_in_one_line(
    didi: Didi, skills: str, args: list[str], code: int, message: str
) -> None:
    out = didi("export", skills, *args)
    assert out.code == code and message in out.stderr, out.stderr
    assert len(out.stderr.splitlines()) == 1
