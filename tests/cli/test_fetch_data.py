"""fetch-data from the command line: the happy paths and every bad input of the foundation."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest

from conftest import Result
from data.formats import write_lerobot, write_minari_arrow
from didi_cli.data.episodes import read_episodes, read_eval_labels
from didi_cli.errors import ExitCode
from didi_cli.store import Store
from helpers import (
    SHARED_PUSHT,
    Server,
    episode_arrays,
    store_files,
    write_d4rl,
    write_minari,
    write_zarr,
)

Didi = Callable[..., Result]


def assert_clean_failure(result: Result, code: ExitCode, needle: str) -> None:
    assert result.code == code, result.stderr
    lines = [ln for ln in result.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and needle in lines[0], result.stderr
    assert "Traceback" not in result.stderr + result.stdout


def test_help_and_version_from_a_real_process() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "didi_cli", "--help"], capture_output=True, text=True
    )
    assert out.returncode == 0
    for command in ("fetch-data", "list", "show", "doctor"):
        assert command in out.stdout
    version = subprocess.run(
        [sys.executable, "-m", "didi_cli", "--version"], capture_output=True, text=True
    )
    assert version.stdout.startswith("didi ")


def test_import_d4rl_json_and_show(didi: Didi, store: Path, tmp_path: Path) -> None:
    arrays = episode_arrays([5, 7, 4])
    path = write_d4rl(tmp_path / "toy.hdf5", arrays)
    result = didi("fetch-data", "toy", "--from", str(path), "--json")
    assert result.code == 0, result.stderr
    obj = result.json()
    assert obj["artifact"] == "dataset/toy@v1"
    assert obj["metrics"]["episodes"] == 3 and obj["metrics"]["transitions"] == 16
    artifact = Store(store).resolve("dataset/toy")
    got = read_episodes(artifact.file("data.h5"))
    np.testing.assert_array_equal(got.observations, arrays["observations"])
    assert artifact.manifest.parents[0].ref == str(path.resolve())
    shown = didi("show", "-", "--json", stdin=result.stdout)  # pipes chain through '-'
    assert shown.json()["artifact"] == "dataset/toy@v1"
    assert len(shown.json()["manifest"]["info"]["stats"]["observations"]["mean"]) == 3
    again = didi("fetch-data", "toy", "--from", str(path), "--json")
    assert again.json()["artifact"] == "dataset/toy@v1" and again.json()["reused"] is True
    forced = didi("fetch-data", "toy", "--from", str(path), "--json", "--force")
    assert forced.json()["artifact"] == "dataset/toy@v2"


def test_import_minari_directory(didi: Didi, store: Path, tmp_path: Path) -> None:
    arrays = episode_arrays([3, 3, 6])
    root = write_minari(tmp_path / "mujoco" / "toy" / "expert-v0", arrays)
    result = didi("fetch-data", "mujoco/toy/expert-v0", "--from", str(root), "--json")
    assert result.json()["artifact"] == "dataset/mujoco-toy-expert-v0@v1"
    got = read_episodes(Store(store).resolve("dataset/mujoco-toy-expert-v0").file("data.h5"))
    assert got.episode_ends.tolist() == [3, 6, 12]


@pytest.mark.skipif(not SHARED_PUSHT.exists(), reason="shared Push-T data not present")
def test_pusht_human_from_shared_copy(didi: Didi, store: Path) -> None:
    result = didi("fetch-data", "pusht-human", "--from", str(SHARED_PUSHT), "--json")
    assert result.code == 0, result.stderr
    metrics = result.json()["metrics"]
    assert (metrics["episodes"], metrics["transitions"]) == (206, 25650)
    artifact = Store(store).resolve("dataset/pusht-human")
    episodes = read_episodes(artifact.file("data.h5"))
    # rewards come from the simulator's goal coverage: in [0, 1] and not all zero
    assert episodes.rewards.min() >= 0.0 and episodes.rewards.max() <= 1.0
    assert episodes.rewards.mean() > 0.05
    assert read_eval_labels(artifact.file("data.h5")) is None


def test_pusht_human_ships_with_didi_and_imports_offline(
    didi: Didi, store: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_network(*args: object, **kwargs: object) -> None:
        raise AssertionError("the bundled copy must not touch the network")

    monkeypatch.setattr("didi_cli.data.fetch.download", no_network)
    result = didi("fetch-data", "pusht-human", "--json")
    assert result.code == 0, result.stderr
    assert "ships with didi" in result.stderr
    metrics = result.json()["metrics"]
    assert (metrics["episodes"], metrics["transitions"]) == (206, 25650)
    artifact = Store(store).resolve("dataset/pusht-human")
    assert artifact.manifest.parents[0].ref == "didi_cli/data/bundled/pusht-human.hdf5"
    assert artifact.manifest.config["env"] == "didi/PushT-legacy-v0"
    assert didi("fetch-data", "pusht-human", "--json").json()["reused"]
    if SHARED_PUSHT.exists():  # the same episodes as the import of the archive's store
        bundled = read_episodes(artifact.file("data.h5"))
        didi("fetch-data", "pusht-human", "--from", str(SHARED_PUSHT), "--name", "x", "--json")
        zarr = read_episodes(Store(store).resolve("dataset/pusht-human").file("data.h5"))
        for key in ("observations", "actions", "rewards", "terminals", "timeouts"):
            assert np.array_equal(getattr(bundled, key), getattr(zarr, key)), key


def test_download_asks_for_a_url(didi: Didi, store: Path) -> None:
    for name in ("push-t-mix", "lerobot-pusht"):  # generated; a Hub dataset, always fetched
        result = didi("fetch-data", name, "--download")
        assert result.code == ExitCode.USAGE and "--download" in result.stderr


def test_the_list_reads_at_any_width(store: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "didi_cli", "fetch-data", "--list", "--store", str(store)],
        capture_output=True, text=True, env={**os.environ, "COLUMNS": "40"}, check=True,
    ).stdout  # fmt: skip
    lines = out.splitlines()
    assert lines[0].startswith("pusht-human") and "ships with didi" in out
    assert max(len(line) for line in lines) <= 40
    # the description indented under its name, not a word a line
    assert any(line.startswith("    206 human Push-T demos") for line in lines)


def test_list_registry(didi: Didi, store: Path) -> None:
    result = didi("fetch-data", "--list", "--json")
    names = {d["name"] for d in result.json()["datasets"]}
    assert {"pusht-human", "push-t-mix", "push-f-mix", "push-7-mix"} <= names
    for env in ("halfcheetah", "hopper", "walker2d"):
        for kind in ("medium", "medium-replay", "medium-expert"):
            assert f"{env}-{kind}-v2" in names


# ---- bad input: one line, documented exit code, no traceback, store unchanged ------------
def _truncated(tmp_path: Path) -> Path:
    path = write_d4rl(tmp_path / "cut.hdf5", episode_arrays([50, 50]))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return path


def _corrupt(tmp_path: Path) -> Path:
    path = tmp_path / "junk.hdf5"
    path.write_bytes(np.random.default_rng(0).bytes(4096))
    return path


def _missing_key(tmp_path: Path) -> Path:
    arrays = episode_arrays([4, 4])
    del arrays["actions"]
    return write_d4rl(tmp_path / "nokey.hdf5", arrays)


def _nan(tmp_path: Path) -> Path:
    arrays = episode_arrays([4, 4])
    arrays["observations"][5, 1] = np.nan
    return write_d4rl(tmp_path / "nan.hdf5", arrays)


def _inf(tmp_path: Path) -> Path:
    arrays = episode_arrays([4, 4])
    arrays["rewards"][2] = np.inf
    return write_d4rl(tmp_path / "inf.hdf5", arrays)


def _mismatched(tmp_path: Path) -> Path:
    arrays = episode_arrays([4, 4])
    arrays["actions"] = arrays["actions"][:-1]
    return write_d4rl(tmp_path / "short.hdf5", arrays)


def _empty_d4rl(tmp_path: Path) -> Path:
    arrays = {k: v[:0] for k, v in episode_arrays([4]).items()}
    return write_d4rl(tmp_path / "empty.hdf5", arrays)


def _empty_minari_episode(tmp_path: Path) -> Path:
    root = write_minari(tmp_path / "m", episode_arrays([3, 3]))
    with h5py.File(root / "data" / "main_data.hdf5", "a") as f:
        g = f.create_group("episode_2")
        g.create_dataset("observations", data=np.zeros((1, 3), np.float32))
        for key in ("actions", "rewards", "terminations", "truncations"):
            g.create_dataset(key, data=np.zeros((0,), np.float32))
    return root


def _empty_zarr_episode(tmp_path: Path) -> Path:
    zeros = np.zeros((6, 5), np.float32)
    return write_zarr(tmp_path / "e.zarr", zeros, zeros[:, :2], np.array([3, 3, 6]))


BAD_FILES = {
    "missing file": (lambda p: p / "does-not-exist.hdf5", "file not found"),
    "truncated": (_truncated, "truncated or corrupt"),
    "corrupt": (_corrupt, "truncated or corrupt"),
    "missing key": (_missing_key, "lacks the key(s) actions"),
    "nan": (_nan, "NaN or inf"),
    "inf": (_inf, "NaN or inf"),
    "mismatched lengths": (_mismatched, "rows but 'observations' has"),
    "empty dataset": (_empty_d4rl, "no transitions"),
    "empty minari episode": (_empty_minari_episode, "episode_2 is empty"),
    "empty zarr episode": (_empty_zarr_episode, "empty or overlapping"),
}


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_bad_files_fail_cleanly(case: str, didi: Didi, store: Path, tmp_path: Path) -> None:
    make, needle = BAD_FILES[case]
    didi("fetch-data", "good", "--from", str(write_d4rl(tmp_path / "g.hdf5", episode_arrays([3]))))
    before = store_files(store)
    result = didi("fetch-data", "bad", "--from", str(make(tmp_path)), "--json")
    assert_clean_failure(result, ExitCode.DATA, needle)
    assert result.json()["artifact"] is None  # --json still prints one object
    assert store_files(store) == before


def test_unknown_dataset_and_config_key(didi: Didi, store: Path, tmp_path: Path) -> None:
    assert_clean_failure(
        didi("fetch-data", "no-such-set"), ExitCode.USAGE, "unknown dataset 'no-such-set'"
    )
    path = write_d4rl(tmp_path / "ok.hdf5", episode_arrays([3]))
    assert_clean_failure(
        didi("fetch-data", "x", "--from", str(path), "--set", "bogus=1"),
        ExitCode.USAGE,
        "unknown config key 'bogus'",
    )
    assert_clean_failure(
        didi("fetch-data", "push-t-mix", "--set", "episodez=3"), ExitCode.USAGE, "episodez"
    )
    assert store_files(store) == {}


def test_checksum_mismatch_on_local_copy(
    didi: Didi, store: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    registry = tmp_path / "extra.toml"
    registry.write_text(
        '[pinned]\ndescription = "x"\nformat = "d4rl"\n'
        f'url = "http://127.0.0.1:9/pinned.hdf5"\nsha256 = "{"a" * 64}"\n'
    )
    monkeypatch.setenv("DIDI_DATASETS", str(registry))
    path = write_d4rl(tmp_path / "pinned.hdf5", episode_arrays([3]))
    assert_clean_failure(
        didi("fetch-data", "pinned", "--from", str(path)), ExitCode.INTEGRITY, "checksum mismatch"
    )
    assert store_files(store) == {}


def test_debug_shows_the_traceback(didi: Didi, store: Path) -> None:
    with pytest.raises(Exception, match="unknown dataset"):
        didi("fetch-data", "no-such-set", "--debug")


def test_download_cut_resume_and_offline(
    didi: Didi, store: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    arrays = episode_arrays([40, 60, 50])
    payload = write_d4rl(tmp_path / "remote.hdf5", arrays).read_bytes()
    server = Server(payload)
    try:
        registry = tmp_path / "extra.toml"
        registry.write_text(
            f'[remote]\ndescription = "x"\nformat = "d4rl"\nurl = "{server.url}"\nsha256 = ""\n'
            '[offline]\ndescription = "x"\nformat = "d4rl"\nurl = "http://127.0.0.1:9/x.hdf5"\n'
        )
        monkeypatch.setenv("DIDI_DATASETS", str(registry))
        server.cut_after = len(payload) // 3
        cut = didi("fetch-data", "remote", "--json")
        assert_clean_failure(cut, ExitCode.NETWORK, "run the command again to resume")
        assert Store(store).list() == []
        done = didi("fetch-data", "remote", "--json")
        assert done.code == 0, done.stderr
        assert server.ranges[-1] == f"bytes={len(payload) // 3}-"
        assert "recorded sha256" in done.stderr
        got = read_episodes(Store(store).resolve(done.json()["artifact"]).file("data.h5"))
        np.testing.assert_array_equal(got.actions, arrays["actions"])
        offline = didi("fetch-data", "offline")
        assert_clean_failure(offline, ExitCode.NETWORK, "didi fetch-data offline --from PATH")
    finally:
        server.httpd.shutdown()


def test_generated_dataset_is_reproducible_and_labels_stay_out_of_training(
    didi: Didi, store: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    args = ("fetch-data", "push-f-mix", "--set", "episodes=8", "--seed", "3", "--json", "--force")
    first, second = didi(*args), didi(*args)
    other = didi("fetch-data", "push-f-mix", "--set", "episodes=8", "--seed", "4", "--json")
    paths = [
        Store(store).resolve(r.json()["artifact"]).file("data.h5") for r in (first, second, other)
    ]
    with h5py.File(paths[0]) as a, h5py.File(paths[1]) as b, h5py.File(paths[2]) as c:
        for key in ("observations", "actions", "rewards", "terminals", "timeouts", "infos/mode"):
            assert a[key][()].tobytes() == b[key][()].tobytes(), key
        assert a["observations"][()].tobytes() != c["observations"][()].tobytes()
    assert first.json()["metrics"]["modes"] == 4
    # Structural: the training reader never opens infos/, and Episodes has no field for it.
    opened: list[str] = []
    original = h5py.Group.__getitem__

    def spy(self: h5py.Group, key: str) -> object:
        opened.append(key)
        return original(self, key)

    monkeypatch.setattr(h5py.Group, "__getitem__", spy)
    episodes = read_episodes(paths[0])
    assert opened and not any("infos" in k for k in opened)
    assert not hasattr(episodes, "mode") and not hasattr(episodes, "infos")
    assert read_eval_labels(paths[0]) is not None  # evaluation can still read them


# ---- LeRobot, the Hugging Face Hub, Minari ----------------------------------------------
COMMIT = "0123456789abcdef0123456789abcdef01234567"


def _said(result: Result) -> str:
    """stderr with the console's line wrapping undone."""
    return " ".join(result.stderr.split())


@pytest.mark.parametrize("version", ["v2.1", "v3.0"])
def test_import_lerobot_directory(didi: Didi, store: Path, tmp_path: Path, version: str) -> None:
    pytest.importorskip("pyarrow")
    arrays = episode_arrays([5, 7, 4], obs_dim=2)
    root = write_lerobot(tmp_path / "pusht", arrays, version)
    result = didi("fetch-data", "my-pusht", "--from", str(root), "--json")
    assert result.code == 0, result.stderr
    assert "observation.image (video)" in _said(result)  # what was left out is said
    artifact = Store(store).resolve(result.json()["artifact"])
    got = read_episodes(artifact.file("data.h5"))
    for key, value in arrays.items():
        np.testing.assert_array_equal(getattr(got, key), value, err_msg=key)
    assert artifact.manifest.info["source_format"] == "lerobot"
    again = didi("fetch-data", "my-pusht", "--from", str(root), "--format", "lerobot", "--json")
    assert again.json()["reused"] is True


def _fake_hub(
    monkeypatch: pytest.MonkeyPatch, source: Path, cache: Path
) -> list[dict[str, object]]:
    """huggingface_hub.snapshot_download copying from ``source`` what the patterns allow
    into a cache laid out as the Hub's (snapshots/<commit>); records each call."""
    import fnmatch
    import shutil

    huggingface_hub = pytest.importorskip("huggingface_hub")
    calls: list[dict[str, object]] = []

    def snapshot_download(repo_id: str, **kwargs: object) -> str:
        calls.append({"repo_id": repo_id, **kwargs})
        patterns = kwargs["allow_patterns"]
        assert isinstance(patterns, list)
        target = cache / f"datasets--{repo_id.replace('/', '--')}" / "snapshots" / COMMIT
        for file in sorted(source.rglob("*")):
            rel = file.relative_to(source).as_posix()
            if file.is_file() and any(fnmatch.fnmatch(rel, p) for p in patterns):
                (target / rel).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy(file, target / rel)
        return str(target)

    monkeypatch.setattr(huggingface_hub, "snapshot_download", snapshot_download)
    return calls


def test_hub_dataset_downloads_meta_and_data_only(
    didi: Didi, store: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("pyarrow")
    arrays = episode_arrays([6, 4, 5], obs_dim=2)  # lerobot/pusht: the agent's x, y only
    source = write_lerobot(tmp_path / "hub", arrays, "v3.0")
    (source / "videos" / "observation.image" / "chunk-000").mkdir(parents=True)
    (source / "videos" / "observation.image" / "chunk-000" / "file-000.mp4").write_bytes(b"x")
    calls = _fake_hub(monkeypatch, source, tmp_path / "hf-cache")
    result = didi("fetch-data", "lerobot/pusht", "--json")
    assert result.code == 0, result.stderr
    assert calls == [
        {
            "repo_id": "lerobot/pusht",
            "repo_type": "dataset",
            "revision": None,
            "allow_patterns": ["meta/*", "data/*"],
        }
    ]
    snapshot = tmp_path / "hf-cache" / "datasets--lerobot--pusht" / "snapshots" / COMMIT
    assert not (snapshot / "videos").exists()
    assert result.json()["artifact"] == "dataset/lerobot-pusht@v1"
    artifact = Store(store).resolve("dataset/lerobot-pusht")
    assert artifact.manifest.parents[0].ref == f"hf://datasets/lerobot/pusht@{COMMIT}"
    got = read_episodes(artifact.file("data.h5"))
    np.testing.assert_array_equal(got.actions, arrays["actions"])
    assert got.episode_ends.tolist() == [6, 10, 15]
    # 2-d states do not fit didi's Push-T (5-d): no env, and the reason is said
    assert artifact.manifest.info["env"] is None
    assert (
        "names didi/PushT-legacy-v0, but the env's observations have 5 columns, the data's 2"
        in _said(result)
    )
    # the registry's alias fetches the same Hub dataset into the same artifact name
    alias = didi("fetch-data", "lerobot-pusht", "--json")
    assert alias.code == 0, alias.stderr
    assert alias.json()["artifact"] == "dataset/lerobot-pusht@v1" and alias.json()["reused"]


def test_hub_pusht_with_full_state_gets_didis_env(
    didi: Didi, store: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("pyarrow")
    arrays = episode_arrays([4, 4], obs_dim=5)
    _fake_hub(monkeypatch, write_lerobot(tmp_path / "hub", arrays, "v2.1"), tmp_path / "cache")
    result = didi("fetch-data", "lerobot/pusht", "--set", "revision=v2.1", "--json")
    assert result.code == 0, result.stderr
    artifact = Store(store).resolve(result.json()["artifact"])
    assert artifact.manifest.info["env"] == "didi/PushT-legacy-v0"
    assert artifact.manifest.config["revision"] == "v2.1"


def test_hub_without_huggingface_hub(
    didi: Didi, store: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "huggingface_hub", None)  # import now fails
    result = didi("fetch-data", "lerobot/pusht", "--json")
    assert_clean_failure(result, ExitCode.USAGE, 'pip install "didi-cli[lerobot]"')
    assert result.json()["artifact"] is None
    assert store_files(store) == {}


def test_hub_unreachable(
    didi: Didi, store: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    constants = pytest.importorskip("huggingface_hub.constants")
    monkeypatch.setattr(constants, "ENDPOINT", "http://127.0.0.1:9")  # nothing listens there
    monkeypatch.setattr(constants, "HF_HUB_CACHE", str(tmp_path / "hf-cache"))
    result = didi("fetch-data", "lerobot/pusht")
    assert_clean_failure(result, ExitCode.NETWORK, "cannot reach the Hugging Face Hub")
    assert "didi fetch-data lerobot/pusht --from DIR" in _said(result)
    assert store_files(store) == {}


@pytest.mark.parametrize("extra", [("--format", "minari"), ()])
def test_minari_id_not_downloaded(
    didi: Didi, store: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, extra: tuple[str, ...]
) -> None:
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    result = didi("fetch-data", "D4RL/door/human-v2", *extra)
    assert_clean_failure(result, ExitCode.DATA, "run `minari download D4RL/door/human-v2`")


def test_minari_arrow_from_the_minari_root_with_its_env(
    didi: Didi, store: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("pyarrow")
    arrays = episode_arrays([5, 7, 4], obs_dim=5)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    write_minari_arrow(tmp_path / "minari" / "test" / "toy" / "arrow-v0", arrays, refs=(-1.0, 3.0))
    result = didi("fetch-data", "test/toy/arrow-v0", "--json")
    assert result.code == 0, result.stderr
    artifact = Store(store).resolve("dataset/test-toy-arrow-v0")
    assert artifact.manifest.info["env"] == "didi/PushT-v0"  # rollouts need no --env
    notes = artifact.manifest.info["notes"]
    assert (notes["ref_min_score"], notes["ref_max_score"]) == (-1.0, 3.0)
    starts = [0, 5, 12]
    returns = np.add.reduceat(arrays["rewards"].astype(np.float64), starts)
    expected = 100 * (returns - -1.0) / 4.0
    assert result.json()["metrics"]["normalized_score_mean"] == round(float(expected.mean()), 4)
    got = read_episodes(artifact.file("data.h5"))
    np.testing.assert_array_equal(got.observations, arrays["observations"])


def test_minari_env_didi_cannot_build_is_left_out(didi: Didi, store: Path, tmp_path: Path) -> None:
    pytest.importorskip("pyarrow")
    # an id nothing installed registers (Gymnasium Robotics registers Adroit ids on import)
    root = write_minari_arrow(tmp_path / "m", episode_arrays([3, 3]), env_id="PandaReach-v3")
    result = didi("fetch-data", "door", "--from", str(root), "--json")
    assert result.code == 0, result.stderr
    assert Store(store).resolve("dataset/door").manifest.info["env"] is None
    assert "the source names PandaReach-v3, but didi cannot build it" in _said(result)


@pytest.mark.parametrize("fmt", ["d4rl", "minari", "zarr", "lerobot"])
def test_missing_from_path_is_not_found_in_every_format(
    didi: Didi, store: Path, tmp_path: Path, fmt: str
) -> None:
    missing = str(tmp_path / "nowhere")
    result = didi("fetch-data", "x", "--from", missing, "--format", fmt, "--json")
    assert_clean_failure(result, ExitCode.DATA, f"file not found: {missing}")


def test_reward_less_d4rl_and_a_pickle(didi: Didi, store: Path, tmp_path: Path) -> None:
    arrays = episode_arrays([4, 5])
    del arrays["rewards"]
    result = didi("fetch-data", "norew", "--from", str(write_d4rl(tmp_path / "n.hdf5", arrays)))
    assert result.code == 0, result.stderr
    assert "no rewards" in _said(result)
    got = read_episodes(Store(store).resolve("dataset/norew").file("data.h5"))
    assert got.episode_ends.tolist() == [4, 9] and not got.rewards.any()
    pickled = tmp_path / "data.hdf5"
    pickled.write_bytes(pickle.dumps({"observations": [0.0]}))
    bad = didi("fetch-data", "pkl", "--from", str(pickled))
    assert_clean_failure(bad, ExitCode.DATA, "is not a readable HDF5 file (it is a Python pickle)")
