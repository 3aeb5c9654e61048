"""The malformed-input battery: every subcommand, driven through the real entry point with
inputs a careless or hostile user gives it. For each: the documented exit code, one line on
stderr (the error), exactly one JSON object on stdout, the store's files byte-identical
before and after, and a directory beside the store untouched."""

from __future__ import annotations

import json
import shutil
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import pytest

from conftest import Result
from didi_cli.errors import ExitCode
from didi_cli.store import MANIFEST, sha256_file
from helpers import episode_arrays, store_files, write_d4rl, write_minari, write_zarr

Didi = Callable[..., Result]
USAGE, DATA, INTEGRITY, STORE = ExitCode.USAGE, ExitCode.DATA, ExitCode.INTEGRITY, ExitCode.STORE
ESCAPE = "../../../../victim/x"  # from <store>/.runs/<kind>-NAME to the victim beside it
TINY = (
    "--set",
    "horizon=8",
    "--set",
    "channels=8",
    "--set",
    "dim_mults=[1, 2]",
    "--set",
    "diffusion_steps=10",
)


@dataclass(frozen=True)
class Place:
    """Where a case runs: the store, a scratch directory, and the victim beside the store."""

    store: Path
    tmp: Path

    @property
    def victim(self) -> Path:
        return self.store.parent / "victim"


# ---- crafted artifacts and files ---------------------------------------------------------
def _copy_artifact(store: Path, kind: str, name: str, new_name: str) -> Path:
    """A copy of kind/name@v1 published under ``new_name`` (manifest rewritten to match)."""
    target = store / kind / new_name / "v1"
    shutil.copytree(store / kind / name / "v1", target)
    manifest = json.loads((target / MANIFEST).read_text())
    manifest["name"] = new_name
    (target / MANIFEST).write_text(json.dumps(manifest))
    return target


def _replace_file(artifact: Path, file: str, payload: bytes | None, *, rehash: bool) -> None:
    path = artifact / file
    if payload is None:
        path.unlink()
        return
    path.write_bytes(payload)
    if rehash:  # the manifest vouches for the new bytes: only loading can tell they are bad
        manifest = json.loads((artifact / MANIFEST).read_text())
        manifest["files"][file] = {"sha256": sha256_file(path), "bytes": len(payload)}
        (artifact / MANIFEST).write_text(json.dumps(manifest))


@pytest.fixture(scope="module")
def hostile(trained: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The session's trained store plus damaged and crafted artifacts, and a victim."""
    root = tmp_path_factory.mktemp("hostile")
    store = root / "store"
    shutil.copytree(trained, store)
    garbage = np.random.default_rng(0).bytes(2048)
    _replace_file(
        _copy_artifact(store, "prior", "push-t-mix", "garbage-weights"),
        "model.pt",
        garbage,
        rehash=True,
    )
    _replace_file(
        _copy_artifact(store, "prior", "push-t-mix", "tampered"), "model.pt", garbage, rehash=False
    )
    _replace_file(
        _copy_artifact(store, "prior", "push-t-mix", "no-weights"), "model.pt", None, rehash=False
    )
    import torch

    other = root / "other.pt"
    torch.save({"weight": torch.zeros(3)}, other)  # a real state dict of another model
    _replace_file(
        _copy_artifact(store, "prior", "push-t-mix", "other-model"),
        "model.pt",
        other.read_bytes(),
        rehash=True,
    )
    _replace_file(
        _copy_artifact(store, "skills", "push-t-mix", "garbage-policy"),
        "policy.pt",
        garbage,
        rehash=True,
    )
    _replace_file(
        _copy_artifact(store, "dataset", "push-t-mix", "tampered"), "data.h5", garbage, rehash=False
    )
    broken = store / "dataset" / "broken" / "v1"
    broken.mkdir(parents=True)
    (broken / MANIFEST).write_text("{not json")
    # manifests whose names would lead a run to <root>/victim/x (.runs/prior-../../../..)
    for kind in ("dataset", "prior"):
        evil = root / "handed-over" / kind / "evil" / "v1"
        shutil.copytree(store / kind / "push-t-mix" / "v1", evil)
        manifest = json.loads((evil / MANIFEST).read_text())
        (evil / MANIFEST).write_text(json.dumps({**manifest, "name": ESCAPE}))
    # a valid manifest in a place that does not match it
    moved = root / "moved" / "somewhere"
    shutil.copytree(store / "dataset" / "push-t-mix" / "v1", moved)
    # prior whose recorded dataset points outside the store
    escaping = _copy_artifact(store, "prior", "push-t-mix", "escaping")
    manifest = json.loads((escaping / MANIFEST).read_text())
    manifest["config"]["dataset"] = "../outside"
    (escaping / MANIFEST).write_text(json.dumps(manifest))
    (root / "victim" / "x").mkdir(parents=True)
    (root / "victim" / "x" / "precious").write_text("keep me")
    return store


# ---- bad files for fetch-data --------------------------------------------------------------
def _h5(tmp: Path, name: str, **replace: object) -> Path:
    arrays: dict[str, object] = dict(episode_arrays([4, 4]))
    arrays.update(replace)
    path = tmp / name
    with h5py.File(path, "w") as f:
        for key, value in arrays.items():
            if value is None:
                continue
            if isinstance(value, dict):
                f.create_group(key)
            else:
                f.create_dataset(key, data=value)
    return path


def _declared_huge(tmp: Path) -> Path:
    path = tmp / "huge.hdf5"
    arrays = episode_arrays([25, 25])
    with h5py.File(path, "w") as f:
        for key, value in arrays.items():
            if key != "observations":
                f.create_dataset(key, data=value)
        f.create_dataset("observations", shape=(50, 4_000_000), dtype=np.float32)
    return path


def _chunk_hole(tmp: Path) -> Path:
    path = tmp / "holes.hdf5"
    arrays = episode_arrays([40, 40])
    with h5py.File(path, "w") as f:
        for key, value in arrays.items():
            if key != "observations":
                f.create_dataset(key, data=value)
        d = f.create_dataset("observations", shape=(80, 3), dtype=np.float32, chunks=(10, 3))
        d[:40] = 1.0  # half the chunks never written
    return path


def _zarr(tmp: Path, name: str) -> Path:
    rng = np.random.default_rng(0)
    return write_zarr(
        tmp / name,
        rng.normal(size=(400, 5)).astype(np.float32),
        rng.normal(size=(400, 2)).astype(np.float32),
        np.array([100, 250, 400]),
    )


def _zarr_missing_chunk(tmp: Path) -> Path:
    root = _zarr(tmp, "hole.zarr")
    chunks = sorted(p for p in (root / "data" / "state").iterdir() if p.name[0].isdigit())
    chunks[0].unlink()
    return root


def _zarr_bad_chunk(tmp: Path) -> Path:
    root = _zarr(tmp, "bad.zarr")
    meta = json.loads((root / "data" / "state" / ".zarray").read_text())
    if meta.get("compressor") is None:  # a raw chunk would read as noise: cut it instead
        chunk = next(p for p in (root / "data" / "state").iterdir() if p.name[0].isdigit())
        chunk.write_bytes(chunk.read_bytes()[:7])
    else:
        chunk = next(p for p in (root / "data" / "state").iterdir() if p.name[0].isdigit())
        chunk.write_bytes(b"\xff" * 40)
    return root


def _zip_bomb(tmp: Path) -> Path:
    path = tmp / "bomb.zip"
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr(".zgroup", '{"zarr_format": 2}')
        with z.open("data/state/0.0", "w", force_zip64=True) as member:
            block = bytes(1 << 20)
            for _ in range(200):  # 200 MB of zeros, a few hundred kB compressed
                member.write(block)
    return path


def _zip_escape(tmp: Path) -> Path:
    path = tmp / "escape.zip"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr(".zgroup", '{"zarr_format": 2}')
        z.writestr("../../victim/x/precious", "overwritten")
    return path


def _not_zip(tmp: Path) -> Path:
    path = tmp / "cut.zip"
    source = _zarr(tmp, "z.zarr")
    with zipfile.ZipFile(path, "w") as z:
        for file in source.rglob("*"):
            if file.is_file():
                z.write(file, file.relative_to(source).as_posix())
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 30])  # the central directory cut off
    return path


def _minari_bad_key(tmp: Path) -> Path:
    root = write_minari(tmp / "m", episode_arrays([3, 3]))
    with h5py.File(root / "data" / "main_data.hdf5", "a") as f:
        f.move("episode_1", "episode_one")
    return root


def _text(tmp: Path, name: str, data: bytes) -> Path:
    path = tmp / name
    path.write_bytes(data)
    return path


def _d4rl(tmp: Path) -> Path:
    return write_d4rl(tmp / "good.hdf5", episode_arrays([12, 12, 12]))


# ---- the cases ---------------------------------------------------------------------------
Args = Callable[[Place], list[str]]


@dataclass(frozen=True)
class Case:
    args: Args
    code: ExitCode
    needle: str
    stdin: Callable[[Place], str] | None = None


def _fetch(make: Callable[[Path], Path], *extra: str) -> Args:
    return lambda p: ["fetch-data", "bad", "--from", str(make(p.tmp)), *extra]


def _prior(*extra: str) -> Args:
    return lambda p: [
        "train-prior",
        "--dataset",
        "dataset/push-t-mix",
        "--steps",
        "2",
        *TINY,
        *extra,
    ]


def _skills(*extra: str, prior: str = "prior/push-t-mix") -> Args:
    return lambda p: ["train-skills", "--prior", prior, "--steps", "2", *extra]


def _of(*args: str) -> Args:
    return lambda p: list(args)


def _stdin(text: str) -> Callable[[Place], str]:
    return lambda p: text


CASES: dict[str, Case] = {
    # fetch-data
    "unknown dataset": Case(_of("fetch-data", "no-such-data"), USAGE, "unknown dataset"),
    "missing --from": Case(
        lambda p: ["fetch-data", "x", "--from", str(p.tmp / "nope.h5")], DATA, "not found"
    ),
    "unknown format": Case(_fetch(_d4rl, "--format", "parquet"), USAGE, "unknown format"),
    "text file": Case(
        _fetch(lambda t: _text(t, "notes.h5", b"just words\n" * 50)), DATA, "not a readable HDF5"
    ),
    "string observations": Case(
        _fetch(lambda t: _h5(t, "s.h5", observations=["a"] * 8)), DATA, "not numbers"
    ),
    "scalar observations": Case(
        _fetch(lambda t: _h5(t, "c.h5", observations=1.5)), DATA, "is a scalar"
    ),
    "group observations": Case(
        _fetch(lambda t: _h5(t, "g.h5", observations={})), DATA, "is a group"
    ),
    "complex actions": Case(
        _fetch(lambda t: _h5(t, "x.h5", actions=np.ones((8, 2)) * 1j)), DATA, "complex"
    ),
    "string rewards": Case(
        _fetch(lambda t: _h5(t, "r.h5", rewards=["r"] * 8)), DATA, "not numbers"
    ),
    "huge declared shape": Case(_fetch(_declared_huge), DATA, "holds 0"),
    "unwritten chunks": Case(_fetch(_chunk_hole), DATA, "missing 4 of its 8 chunks"),
    "missing key": Case(_fetch(lambda t: _h5(t, "k.h5", actions=None)), DATA, "lacks"),
    "nan observations": Case(
        _fetch(lambda t: _h5(t, "n.h5", observations=np.full((8, 3), np.nan, np.float32))),
        DATA,
        "NaN or inf",
    ),
    "rows mismatched": Case(
        _fetch(lambda t: _h5(t, "m.h5", actions=np.zeros((5, 2)))), DATA, "rows but"
    ),
    "minari bad episode key": Case(_fetch(_minari_bad_key), DATA, "episode_one"),
    "zarr missing chunk": Case(_fetch(_zarr_missing_chunk), DATA, "missing 1 of its"),
    "zarr damaged chunk": Case(_fetch(_zarr_bad_chunk), DATA, "could not be read"),
    "zip bomb": Case(_fetch(_zip_bomb), DATA, "zip bomb"),
    "zip member escapes": Case(_fetch(_zip_escape), DATA, "outside the archive"),
    "zip cut short": Case(_fetch(_not_zip), DATA, "zip"),
    "fetch unknown key": Case(_fetch(_d4rl, "--set", "colour=red"), USAGE, "unknown config key"),
    "generator inf": Case(
        _of("fetch-data", "push-t-mix", "--set", "action_noise=inf"), USAGE, "finite"
    ),
    "generator nan": Case(
        _of("fetch-data", "push-t-mix", "--set", "action_noise=nan"), USAGE, "finite"
    ),
    "config file missing": Case(
        _fetch(_d4rl, "--config", "/nonexistent/c.toml"), USAGE, "config file not found"
    ),
    "config not utf-8": Case(
        lambda p: _fetch(_d4rl, "--config", str(_text(p.tmp, "c.toml", b"env = '\xff\xfe'")))(p),
        USAGE,
        "not UTF-8",
    ),
    "config not toml": Case(
        lambda p: _fetch(_d4rl, "--config", str(_text(p.tmp, "c.toml", b"env = = 3")))(p),
        USAGE,
        "not valid TOML",
    ),
    "dataset name escapes": Case(
        lambda p: ["fetch-data", "../escape", "--from", str(_d4rl(p.tmp))],
        USAGE,
        "invalid artifact name",
    ),
    "dataset name too long": Case(
        lambda p: ["fetch-data", "n" * 300, "--from", str(_d4rl(p.tmp))], USAGE, "up to 100"
    ),
    "fetch bad option": Case(_of("fetch-data", "push-t-mix", "--bogus"), USAGE, "No such option"),
    "fetch bad seed": Case(_of("fetch-data", "push-t-mix", "--seed", "x"), USAGE, "--seed"),
    # train-prior
    "no such dataset": Case(
        _of("train-prior", "--dataset", "dataset/nope"), STORE, "no artifact dataset/nope"
    ),
    "not a reference": Case(
        _of("train-prior", "--dataset", "nope"), USAGE, "not an artifact reference"
    ),
    "reference escapes": Case(
        _of("train-prior", "--dataset", "../escape"), USAGE, "invalid artifact kind"
    ),
    "dataset is a prior": Case(
        _of("train-prior", "--dataset", "prior/push-t-mix"), USAGE, "not a dataset"
    ),
    "run name escapes": Case(
        _prior("--name", "a/../../../victim/x"), USAGE, "invalid artifact name"
    ),
    "run name too long": Case(_prior("--name", "r" * 200), USAGE, "up to 100"),
    "learning rate inf": Case(_prior("--set", "learning_rate=inf"), USAGE, "finite"),
    "learning rate nan": Case(_prior("--set", "learning_rate=nan"), USAGE, "finite"),
    "horizon the u-net cannot halve": Case(
        _prior("--set", "horizon=9"), USAGE, "use a multiple of 2"
    ),
    "odd channels": Case(_prior("--set", "channels=7"), USAGE, "even number"),
    "empty dim_mults": Case(_prior("--set", "dim_mults=[]"), USAGE, "dim_mults"),
    "zero in dim_mults": Case(_prior("--set", "dim_mults=[1, 0]"), USAGE, "dim_mults"),
    "sample steps above diffusion steps": Case(
        _prior("--set", "sample_steps=50"), USAGE, "cannot exceed diffusion_steps"
    ),
    "validation takes most": Case(_prior("--set", "val_fraction=0.9"), USAGE, "training episode"),
    "horizon longer than the episodes": Case(
        _prior("--set", "horizon=4096"), DATA, "as long as the horizon"
    ),
    "zero steps": Case(_prior("--steps", "0"), USAGE, "steps"),
    "negative steps": Case(_prior("--steps", "-3"), USAGE, "steps"),
    "unknown device": Case(_prior("--device", "tpu"), USAGE, "unknown device"),
    "no cuda": Case(_prior("--device", "cuda"), USAGE, "no CUDA device"),
    "stdin not json": Case(
        _of("train-prior", "--dataset", "-"), USAGE, "no JSON object", _stdin("this is not json\n")
    ),
    "stdin error is text": Case(
        _of("train-prior", "--dataset", "-"),
        USAGE,
        "it failed: boom",
        _stdin('{"artifact": null, "error": "boom"}'),
    ),
    "stdin error is a list": Case(
        _of("train-prior", "--dataset", "-"),
        USAGE,
        "produced no artifact",
        _stdin('{"artifact": null, "error": [1, 2]}'),
    ),
    "stdin artifact is a number": Case(
        _of("train-prior", "--dataset", "-"), USAGE, "not a reference", _stdin('{"artifact": 7}')
    ),
    "stdin is a list": Case(
        _of("train-prior", "--dataset", "-"), USAGE, "produced no artifact", _stdin("[1, 2, 3]")
    ),
    "manifest name escapes": Case(
        lambda p: [
            "train-prior",
            "--dataset",
            str(p.store.parent / "handed-over" / "dataset" / "evil" / "v1"),
        ],
        STORE,
        "not a valid artifact kind or name",
    ),
    "prior manifest name escapes": Case(
        lambda p: [
            "train-skills",
            "--steps",
            "2",
            "--prior",
            str(p.store.parent / "handed-over" / "prior" / "evil" / "v1"),
        ],
        STORE,
        "not a valid artifact kind or name",
    ),
    "store is a file": Case(
        lambda p: [
            "train-prior",
            "--dataset",
            "dataset/push-t-mix",
            "--store",
            str(_text(p.tmp, "store.txt", b"not a directory")),
        ],
        STORE,
        "not a directory",
    ),
    "manifest elsewhere": Case(
        lambda p: ["train-prior", "--dataset", str(p.store.parent / "moved" / "somewhere")],
        STORE,
        "sits at",
    ),
    "dataset tampered": Case(
        _of("train-prior", "--dataset", "dataset/tampered"), INTEGRITY, "does not match its sha256"
    ),
    "damaged manifest": Case(
        _of("train-prior", "--dataset", "dataset/broken"), STORE, "is damaged"
    ),
    "prior bad option": Case(_of("train-prior", "--dataset"), USAGE, "requires an argument"),
    # train-skills
    "prior is a dataset": Case(
        _of("train-skills", "--prior", "dataset/push-t-mix"), USAGE, "not a prior"
    ),
    "no such prior": Case(_of("train-skills", "--prior", "prior/nope"), STORE, "no artifact"),
    "zero skills": Case(_skills("--skills", "0"), USAGE, "skills"),
    "unknown method": Case(_skills("--set", "method=magic"), USAGE, "method"),
    "bank steps above the prior's": Case(
        _skills("--set", "bank_steps=50"), USAGE, "exceeds the prior's diffusion_steps"
    ),
    "execute beyond the plan": Case(
        _skills("--set", "execute=99"), USAGE, "exceeds the plan's length"
    ),
    "skills odd channels": Case(_skills("--set", "channels=3"), USAGE, "even number"),
    "disc rate inf": Case(_skills("--set", "disc_learning_rate=inf"), USAGE, "finite"),
    "noise levels crossed": Case(
        _skills("--set", "noise_low=0.5", "--set", "noise_high=0.1"),
        USAGE,
        "cannot exceed noise_high",
    ),
    "skills horizon mismatch": Case(
        _skills("--set", "dim_mults=[1, 2, 4, 8, 16]"), USAGE, "use a multiple of 16"
    ),
    "vae method on a diffusion prior": Case(
        _skills("--set", "method=vae-di"), USAGE, "distils a vae prior"
    ),
    "garbage weights": Case(_skills(prior="prior/garbage-weights"), STORE, "not a weights file"),
    "weights of another model": Case(
        _skills(prior="prior/other-model"), STORE, "do not fit the model"
    ),
    "weights tampered": Case(
        _skills(prior="prior/tampered"), INTEGRITY, "does not match its sha256"
    ),
    "weights missing": Case(_skills(prior="prior/no-weights"), STORE, "'model.pt' is missing"),
    "recorded dataset escapes": Case(
        _skills(prior="prior/escaping"), USAGE, "invalid artifact kind"
    ),
    "skills run name escapes": Case(
        _skills("--name", "../../victim/x"), USAGE, "invalid artifact name"
    ),
    # evaluate
    "evaluate a prior": Case(_of("evaluate", "prior/push-t-mix"), USAGE, "not skills"),
    "evaluate unknown metric": Case(
        _of("evaluate", "skills/push-t-mix", "--metric", "speed"), USAGE, "unknown metric"
    ),
    "evaluate bad starts": Case(
        _of("evaluate", "skills/push-t-mix", "--starts", "middle"), USAGE, "starts"
    ),
    "evaluate zero samples": Case(
        _of("evaluate", "skills/push-t-mix", "--samples", "0"), USAGE, "samples"
    ),
    "evaluate negative episodes": Case(
        _of("evaluate", "skills/push-t-mix", "--episodes", "-1"), USAGE, "episodes"
    ),
    "evaluate missing skills": Case(_of("evaluate", "skills/nope"), STORE, "no artifact"),
    "evaluate garbage policy": Case(
        _of("evaluate", "skills/garbage-policy"), STORE, "not a weights file"
    ),
    "evaluate export nowhere": Case(
        _of("evaluate", "skills/push-t-mix", "--export", "/nonexistent/dir/out.h5"),
        USAGE,
        "--export",
    ),
    # stitch, interpolate, finetune
    "stitch bad schedule": Case(
        _of("stitch", "skills/push-t-mix", "--schedule", "0:40,x:3"), USAGE, "is not SKILL:STEPS"
    ),
    "stitch skill out of range": Case(
        _of("stitch", "skills/push-t-mix", "--schedule", "0:40,7:40"), USAGE, "out of range"
    ),
    "stitch a dataset": Case(
        _of("stitch", "dataset/push-t-mix", "--schedule", "0:40,1:40"),
        USAGE,
        "not a skills artifact",
    ),
    "interpolate out of range": Case(
        _of("interpolate", "skills/push-t-mix", "--from", "0", "--to", "9"), USAGE, "out of range"
    ),
    "interpolate one step": Case(
        _of("interpolate", "skills/push-t-mix", "--from", "0", "--to", "1", "--steps", "1"),
        USAGE,
        "steps",
    ),
    "finetune unknown task": Case(
        _of("finetune", "skills/push-t-mix", "--task", "push-q"), USAGE, "task"
    ),
    "finetune unknown mode": Case(
        _of("finetune", "skills/push-t-mix", "--task", "push-t", "--mode", "both"), USAGE, "mode"
    ),
    "finetune zero tasks": Case(
        _of("finetune", "skills/push-t-mix", "--task", "push-t", "--tasks", "0"), USAGE, "--tasks"
    ),
    # export
    "export unknown format": Case(
        lambda p: ["export", "skills/push-t-mix", "--format", "pickle", "--out", str(p.tmp / "x")],
        USAGE,
        "unknown export format",
    ),
    "export missing skills": Case(
        lambda p: ["export", "skills/nope", "--out", str(p.tmp / "x")], STORE, "no artifact"
    ),
    "export a prior": Case(
        lambda p: ["export", "prior/push-t-mix", "--out", str(p.tmp / "x")],
        USAGE,
        "not a skills artifact",
    ),
    "export garbage policy": Case(
        lambda p: ["export", "skills/garbage-policy", "--out", str(p.tmp / "x")],
        STORE,
        "not a weights file",
    ),
    "export out is a file": Case(
        lambda p: ["export", "skills/push-t-mix", "--out", str(_text(p.tmp, "f", b"x"))],
        USAGE,
        "is a file",
    ),
    "export out unwritable": Case(
        _of("export", "skills/push-t-mix", "--out", "/sys/didi-export"), USAGE, "cannot write"
    ),
    "export out nowhere": Case(
        _of("export", "skills/push-t-mix", "--out", "/nonexistent/dir/out"), USAGE, "--out"
    ),
    "export onnx to the hub": Case(
        lambda p: [
            "export",
            "skills/push-t-mix",
            "--format",
            "onnx",
            "--hub-repo",
            "a/b",
            "--out",
            str(p.victim / "x"),
        ],
        USAGE,
        "pushes the safetensors export",
    ),
    "export bad hub repo": Case(
        _of("export", "skills/push-t-mix", "--hub-repo", "../../victim"), USAGE, "Hub repository"
    ),
    "export nowhere to": Case(_of("export", "skills/push-t-mix"), USAGE, "nowhere to export"),
    # list, show, doctor, the root
    "list a kind that escapes": Case(_of("list", "../x"), USAGE, "invalid artifact kind"),
    "show missing": Case(_of("show", "skills/nope"), STORE, "no artifact"),
    "show verify tampered": Case(
        _of("show", "dataset/tampered", "--verify"), INTEGRITY, "does not match its sha256"
    ),
    "show damaged manifest": Case(_of("show", "dataset/broken"), STORE, "is damaged"),
    "doctor bad option": Case(_of("doctor", "--bogus"), USAGE, "No such option"),
    "unknown command": Case(_of("train-everything"), USAGE, "No such command"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input_fails_in_one_line_and_changes_nothing(
    case: str, didi: Didi, hostile: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    spec = CASES[case]
    place = Place(hostile, tmp_path)
    monkeypatch.setenv("DIDI_STORE", str(hostile))
    args = spec.args(place)
    stdin = spec.stdin(place) if spec.stdin else None
    store_before, victim_before = store_files(hostile), store_files(place.victim)
    result = didi(args[0], "--json", *args[1:], stdin=stdin)
    assert result.code == spec.code, result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert spec.needle in lines[0], lines[0]
    error = result.json()["error"]
    assert result.json()["artifact"] is None
    assert isinstance(error, dict) and error["code"] == spec.code
    assert store_files(hostile) == store_before
    assert store_files(place.victim) == victim_before


def test_the_battery_is_large_and_covers_every_command(tmp_path: Path) -> None:
    commands = {CASES[c].args(Place(tmp_path / "store", tmp_path))[0] for c in CASES}
    assert len(CASES) >= 60
    assert {
        "fetch-data",
        "train-prior",
        "train-skills",
        "evaluate",
        "stitch",
        "interpolate",
        "finetune",
        "list",
        "show",
        "doctor",
        "export",
    } <= commands
