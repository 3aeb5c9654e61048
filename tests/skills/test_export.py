"""Exports act as the skills do: the module view, safetensors, TorchScript, ONNX, the Hub."""

from __future__ import annotations

import fnmatch
import json
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from didi_cli.errors import DidiError, IntegrityError, StoreError, UsageError
from didi_cli.models.weights import save_torch
from didi_cli.skills import Skills, load_skill_library, load_skills
from didi_cli.skills.behaviour import SkillsModule
from didi_cli.skills.config import SkillsRecord
from didi_cli.skills.export import export_artifact, export_skills
from didi_cli.skills.load import build_executor, build_policy
from didi_cli.store import Artifact, Store
from helpers import random_throughout

OBS, ACT, H = 4, 2, 8
KINDS = {  # a DIDI skill U-Net; the imitation that reads 2 past observations; a mixture
    "skills": {"method": "didi", "skills": 3},
    "history": {"method": "kmeans-di", "skills": 3, "history": 3},
    "mixture": {"method": "single", "skills": 1, "modes": 3, "mixture_hidden": 16},
}


def tiny_skills(store: Store, kind: str, seed: int = 0, **settings: Any) -> Artifact:
    """A skills artifact with random weights and a normaliser away from [-1, 1], written
    as training writes one (no training: export only needs the shapes to be real)."""
    torch.manual_seed(seed)
    record = SkillsRecord.model_validate(
        {
            "channels": 8,
            "dim_mults": (1, 2),
            "idm_lookahead": 3,
            "execute": 1,
            **KINDS[kind],
            **settings,
            "obs_dim": OBS,
            "act_dim": ACT,
            "horizon": H,
            "prior": "prior/tiny@v1",
            "dataset": "dataset/tiny@v1",
        }
    )
    policy = random_throughout(build_policy(record, OBS, ACT, H))
    policy.normalizer.low.copy_(-10 * torch.rand(OBS + ACT) - 1)
    policy.normalizer.high.copy_(50 * torch.rand(OBS + ACT) + 1)
    with store.draft("skills", kind) as draft:
        save_torch(policy.state_dict(), draft.dir / "policy.pt")
        executor = build_executor(record)
        if executor is not None:
            save_torch(executor.state_dict(), draft.dir / "inverse_dynamics.pt")
        draft.config = record.model_dump(mode="json")
    assert draft.artifact is not None
    return draft.artifact


def inputs(skills: Skills, batch: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray, Any]:
    """Raw observations spread over the data's range, convex skill vectors, and the past
    observations where the skills read them."""
    rng = np.random.default_rng(seed)
    low = skills.policy.normalizer.low[:OBS].numpy()
    high = skills.policy.normalizer.high[:OBS].numpy()
    obs = rng.uniform(low, high, size=(batch, OBS)).astype(np.float32)
    z = rng.dirichlet(np.ones(skills.num_skills), size=batch).astype(np.float32)
    past = None
    if skills.history > 1:
        past = rng.uniform(low, high, size=(batch, skills.history - 1, OBS)).astype(np.float32)
    return obs, z, past


@pytest.fixture
def store(tmp_path: Path) -> Store:
    return Store(tmp_path / "store")


def run_export(folder: Path, obs: np.ndarray, z: np.ndarray, past: Any) -> np.ndarray:
    """Actions from an export, run as a user without didi would run it."""
    config = json.loads((folder / "config.json").read_text())
    args = [obs, z] + ([past] if past is not None else [])
    if config["format"] == "torchscript":
        with pytest.warns(DeprecationWarning):  # in torch 2.13; still loads
            traced = torch.jit.load(str(folder / "model.pt"))
        return traced(*(torch.as_tensor(a) for a in args)).numpy()
    if config["format"] == "onnx":
        ort = pytest.importorskip("onnxruntime")
        session = ort.InferenceSession(str(folder / "model.onnx"))
        names = [i["name"] for i in config["inputs"]]
        return session.run(["action"], dict(zip(names, args, strict=True)))[0]
    return load_skills(str(folder)).act(obs, z, past)


@pytest.mark.parametrize("fmt", ["safetensors", "torchscript", "onnx"])
@pytest.mark.parametrize("kind", list(KINDS))
def test_every_export_gives_the_actions_of_act(
    store: Store, tmp_path: Path, kind: str, fmt: str
) -> None:
    for package in {"safetensors": ["safetensors"], "onnx": ["onnx", "onnxscript"]}.get(fmt, []):
        pytest.importorskip(package)
    skills = load_skill_library(tiny_skills(store, kind))
    result = export_skills(skills, fmt, tmp_path / "out")
    assert result.max_abs_diff <= 1e-5
    assert sorted(result.files) == sorted(["config.json", "README.md", result.config["weights"]])
    for batch in (1, 5):
        obs, z, past = inputs(skills, batch)
        got = run_export(tmp_path / "out", obs, z, past)
        assert got.shape == (batch, ACT)
        np.testing.assert_allclose(got, skills.act(obs, z, past), rtol=0, atol=1e-5)


def test_the_module_view_is_act_on_tensors(store: Store) -> None:
    skills = load_skill_library(tiny_skills(store, "skills"))
    module = skills.as_module()
    assert isinstance(module, SkillsModule) and not module.training
    obs, z, _ = inputs(skills, 5)
    with torch.no_grad():
        actions = module(torch.as_tensor(obs), torch.as_tensor(z))
        by_index = module(torch.as_tensor(obs), torch.tensor([0, 1, 2, 0, 1]))
    assert isinstance(actions, torch.Tensor) and actions.device == skills.device
    np.testing.assert_allclose(actions.numpy(), skills.act(obs, z), rtol=0, atol=1e-6)
    one_hot = np.eye(3, dtype=np.float32)[[0, 1, 2, 0, 1]]
    np.testing.assert_allclose(by_index.numpy(), skills.act(obs, one_hot), rtol=0, atol=1e-6)
    # a copy: training it leaves the skills as they were
    before = skills.act(obs, z)
    with torch.no_grad():
        next(module.parameters()).add_(1.0)
    np.testing.assert_array_equal(skills.act(obs, z), before)


def test_the_module_reads_no_past_as_an_episodes_start(store: Store) -> None:
    skills = load_skill_library(tiny_skills(store, "history"))
    module = skills.as_module()
    obs, z, past = inputs(skills, 3)
    repeated = np.repeat(obs[:, None], skills.history - 1, axis=1)
    with torch.no_grad():
        none = module(torch.as_tensor(obs), torch.as_tensor(z)).numpy()
        given = module(torch.as_tensor(obs), torch.as_tensor(z), torch.as_tensor(past)).numpy()
    np.testing.assert_allclose(none, skills.act(obs, z, repeated), rtol=0, atol=1e-6)
    np.testing.assert_allclose(given, skills.act(obs, z, past), rtol=0, atol=1e-6)
    assert np.abs(none - given).max() > 1e-3  # the past is read


def test_a_safetensors_export_reloads_exactly_and_says_what_it_is(
    store: Store, tmp_path: Path
) -> None:
    pytest.importorskip("safetensors")
    artifact = tiny_skills(store, "skills", execute=3)
    skills = load_skill_library(artifact)
    export_artifact(artifact, "safetensors", tmp_path / "out")
    loaded = load_skills(str(tmp_path / "out"))
    assert isinstance(loaded, Skills)
    mine, theirs = skills.as_module().state_dict(), loaded.as_module().state_dict()
    assert mine.keys() == theirs.keys()
    for key, value in mine.items():
        torch.testing.assert_close(theirs[key], value, rtol=0, atol=0)
    assert (loaded.execute, loaded.history, loaded.num_skills) == (3, 1, 3)
    config = json.loads((tmp_path / "out" / "config.json").read_text())
    assert {k: config[k] for k in ("obs_dim", "act_dim", "num_skills", "skill_dim", "horizon",
                                    "execute", "history", "env_id")} == {
        "obs_dim": OBS, "act_dim": ACT, "num_skills": 3, "skill_dim": 3, "horizon": H,
        "execute": 3, "history": 1, "env_id": None,
    }  # fmt: skip
    assert config["source"] == {"artifact": artifact.ref, "sha256": artifact.as_parent("x").sha256}
    assert [i["name"] for i in config["inputs"]] == ["observation", "skill"]
    assert config["outputs"][0]["name"] == "action"
    assert "load_skills" in (tmp_path / "out" / "README.md").read_text()


def test_a_damaged_or_foreign_export_is_refused(store: Store, tmp_path: Path) -> None:
    pytest.importorskip("safetensors")
    artifact = tiny_skills(store, "skills")
    export_artifact(artifact, "safetensors", tmp_path / "out")
    weights = tmp_path / "out" / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:-8] + bytes(8))
    with pytest.raises(IntegrityError, match="sha256"):
        load_skills(str(tmp_path / "out"))
    export_artifact(artifact, "torchscript", tmp_path / "ts")
    with pytest.raises(UsageError, match="torchscript export"):
        load_skills(str(tmp_path / "ts"))
    # a config.json from anywhere (hf://) with nonsense settings: one StoreError, no traceback
    export_artifact(artifact, "safetensors", tmp_path / "bad")
    config = json.loads((tmp_path / "bad" / "config.json").read_text())
    for nonsense in ({"obs_dim": "many"}, {"horizon": -3}, {"execute": "all"}):
        bad = {**config, "skills_config": {**config["skills_config"], **nonsense}}
        if "execute" in nonsense:
            bad = {**config, **nonsense}
        (tmp_path / "bad" / "config.json").write_text(json.dumps(bad))
        with pytest.raises(StoreError, match=r"config\.json is damaged"):
            load_skills(str(tmp_path / "bad"))


def test_an_export_that_acts_otherwise_is_not_written(
    store: Store, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from didi_cli.skills import export

    write = export._WRITERS["torchscript"]

    def off_by_a_little(module: SkillsModule, path: Path) -> None:
        module.policy.normalizer.high.add_(1e-2)
        write(module, path)

    monkeypatch.setitem(export._WRITERS, "torchscript", off_by_a_little)
    skills = load_skill_library(tiny_skills(store, "skills"))
    with pytest.raises(DidiError, match="differ from act"):
        export_skills(skills, "torchscript", tmp_path / "out")
    assert not (tmp_path / "out").exists()
    assert list(tmp_path.iterdir()) == [store.root]  # the staging directory is gone


def test_what_cannot_be_exported_is_refused_in_one_line(store: Store, tmp_path: Path) -> None:
    artifact = tiny_skills(store, "skills")
    with pytest.raises(UsageError, match="use one of: safetensors, torchscript, onnx"):
        export_artifact(artifact, "pickle", tmp_path / "out")
    with pytest.raises(UsageError, match="does not exist"):
        export_artifact(artifact, "torchscript", tmp_path / "no" / "out")
    (tmp_path / "file").write_text("")
    with pytest.raises(UsageError, match="is a file"):
        export_artifact(artifact, "torchscript", tmp_path / "file")
    with pytest.raises(UsageError, match="nowhere"):
        export_artifact(artifact, "torchscript", None)
    diffuser = tiny_skills(store, "skills", method="diffuser")
    with pytest.raises(UsageError, match="Diffuser planner"):
        export_artifact(diffuser, "torchscript", tmp_path / "out")
    in_python = Skills(load_skill_library(artifact).policy)  # no artifact: no settings
    with pytest.raises(UsageError, match="built in Python"):
        export_skills(in_python, "safetensors", tmp_path / "out")
    assert not (tmp_path / "out").exists()


# ---- the Hub, stood in for by a local directory -------------------------------------------
@pytest.fixture
def hub(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """huggingface_hub's upload and download, on a directory of repositories."""
    huggingface_hub = pytest.importorskip("huggingface_hub")
    from huggingface_hub.utils import RepositoryNotFoundError

    root = tmp_path / "hub"

    def create_repo(self: object, repo_id: str, **kwargs: object) -> str:
        (root / repo_id).mkdir(parents=True, exist_ok=True)
        return f"https://huggingface.co/{repo_id}"

    def upload_folder(
        self: object,
        *,
        repo_id: str,
        folder_path: str,
        allow_patterns: list[str] | None = None,
        **kwargs: object,
    ) -> None:  # as the client does: only the files the patterns allow, when given
        for file in Path(folder_path).rglob("*"):
            name = file.relative_to(folder_path).as_posix()
            if file.is_file() and (
                allow_patterns is None or any(fnmatch.fnmatch(name, p) for p in allow_patterns)
            ):
                (root / repo_id / name).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(file, root / repo_id / name)

    class NotFound(RepositoryNotFoundError):
        def __init__(self, message: str) -> None:  # the real one wants an HTTP response
            Exception.__init__(self, message)

    def snapshot_download(repo_id: str, **kwargs: object) -> str:
        if not (root / repo_id).is_dir():
            raise NotFound(f"404: no repository {repo_id}")
        return str(root / repo_id)

    monkeypatch.setattr(huggingface_hub.HfApi, "create_repo", create_repo)
    monkeypatch.setattr(huggingface_hub.HfApi, "upload_folder", upload_folder)
    monkeypatch.setattr(huggingface_hub, "snapshot_download", snapshot_download)
    return root


def test_skills_pushed_to_the_hub_load_back_from_hf(store: Store, hub: Path) -> None:
    pytest.importorskip("safetensors")
    artifact = tiny_skills(store, "history")
    result = export_artifact(artifact, "safetensors", None, hub_repo="someone/tiny-skills")
    assert result.hub_url == "https://huggingface.co/someone/tiny-skills" and result.out is None
    assert sorted(p.name for p in (hub / "someone" / "tiny-skills").iterdir()) == [
        "README.md", "config.json", "model.safetensors",
    ]  # fmt: skip
    assert (
        'load_skills("hf://someone/tiny-skills")'
        in (hub / "someone" / "tiny-skills" / "README.md").read_text()
    )
    skills, loaded = load_skill_library(artifact), load_skills("hf://someone/tiny-skills")
    for batch in (1, 5):
        obs, z, past = inputs(skills, batch)
        np.testing.assert_allclose(loaded.act(obs, z, past), skills.act(obs, z, past), atol=1e-6)
    with pytest.raises(StoreError, match="could not download hf://someone/nothing-here"):
        load_skills("hf://someone/nothing-here")
    with pytest.raises(UsageError, match="not a Hub repository id"):
        load_skills("hf://../../etc")


def test_a_push_from_a_busy_out_directory_sends_the_export_only(
    store: Store, hub: Path, tmp_path: Path
) -> None:
    pytest.importorskip("safetensors")
    out = tmp_path / "here"
    out.mkdir()
    (out / "secrets.txt").write_text("not for the Hub")
    (out / "model.onnx").write_bytes(b"an earlier export")
    export_artifact(tiny_skills(store, "skills"), "safetensors", out, hub_repo="someone/x")
    pushed = sorted(p.name for p in (hub / "someone" / "x").iterdir())
    assert pushed == ["README.md", "config.json", "model.safetensors"]


def test_without_huggingface_hub_the_error_names_the_extra(
    store: Store, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "huggingface_hub", None)  # import raises ImportError
    with pytest.raises(UsageError, match=r"didi-cli\[hub\]"):
        load_skills("hf://someone/tiny-skills")
    with pytest.raises(UsageError, match=r"didi-cli\[hub\]"):
        export_artifact(tiny_skills(store, "skills"), "safetensors", None, hub_repo="a/b")
