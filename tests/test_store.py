from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from didi_cli.errors import IntegrityError, StoreError, UsageError
from didi_cli.store import MANIFEST, Parent, Store, sha256_file


def _publish(store: Store, name: str, payload: str = "x") -> str:
    with store.draft("dataset", name) as draft:
        (draft.dir / "data.txt").write_text(payload)
        draft.config = {"payload": payload}
        draft.parents = [Parent(ref="http://example/x", sha256="0" * 64)]
        draft.metrics = {"episodes": 3.0}
    assert draft.artifact is not None
    return draft.artifact.ref


def test_publish_versions_manifest_and_resolve(tmp_path: Path) -> None:
    store = Store(tmp_path)
    assert _publish(store, "toy", "a") == "dataset/toy@v1"
    assert _publish(store, "toy", "b") == "dataset/toy@v2"
    latest = store.resolve("dataset/toy")
    assert latest.ref == "dataset/toy@v2"
    m = latest.manifest
    assert (m.kind, m.name, m.version, m.config, m.metrics) == (
        "dataset",
        "toy",
        2,
        {"payload": "b"},
        {"episodes": 3.0},
    )
    assert m.files["data.txt"].sha256 == sha256_file(latest.path / "data.txt")
    assert m.parents[0].ref == "http://example/x"
    assert store.resolve("dataset/toy@v1").file("data.txt").read_text() == "a"
    assert store.resolve(str(latest.path)).ref == "dataset/toy@v2"  # a path works too
    assert [x.ref for x in store.list()] == ["dataset/toy@v1", "dataset/toy@v2"]


def test_resolve_errors_name_the_fix(tmp_path: Path) -> None:
    store = Store(tmp_path)
    _publish(store, "toy")
    with pytest.raises(StoreError, match="no artifact dataset/nope"):
        store.resolve("dataset/nope")
    with pytest.raises(StoreError, match="available: v1"):
        store.resolve("dataset/toy@v9")
    with pytest.raises(UsageError, match="not an artifact reference"):
        store.resolve("no-slash")
    with pytest.raises(UsageError, match="invalid artifact name"):
        _publish(store, "../escape")


def test_failed_draft_leaves_nothing(tmp_path: Path) -> None:
    store = Store(tmp_path)
    with pytest.raises(RuntimeError), store.draft("dataset", "toy") as draft:
        (draft.dir / "half.bin").write_bytes(b"12")
        raise RuntimeError("killed half way")
    assert store.list() == []
    assert list((tmp_path / ".staging").iterdir()) == []


def test_verify_detects_tampering(tmp_path: Path) -> None:
    store = Store(tmp_path)
    _publish(store, "toy")
    artifact = store.resolve("dataset/toy")
    artifact.verify()
    (artifact.path / "data.txt").write_text("tampered")
    with pytest.raises(IntegrityError, match="does not match its sha256"):
        artifact.verify()


_RACE = (
    "import sys; from didi_cli.store import Store\n"
    "for i in range(10):\n"
    "    with Store(sys.argv[1]).draft('dataset', 'race') as d:\n"
    "        (d.dir / 'data.txt').write_text(sys.argv[2] + str(i))\n"
    "    print(d.artifact.ref, flush=True)\n"
)


def test_concurrent_publishers_get_distinct_versions(tmp_path: Path) -> None:
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _RACE, str(tmp_path), f"w{w}-"],
            stdout=subprocess.PIPE,
            text=True,
        )
        for w in range(3)
    ]
    refs = [ref for p in procs for ref in p.communicate(timeout=120)[0].split()]
    assert all(p.returncode == 0 for p in procs)
    assert len(refs) == 30 and len(set(refs)) == 30
    store = Store(tmp_path)
    assert store.versions("dataset", "race") == list(range(1, 31))
    payloads = {store.resolve(ref).file("data.txt").read_text() for ref in refs}
    assert len(payloads) == 30  # no version was overwritten by another writer
    for ref in refs:
        store.resolve(ref).verify()


def test_killed_writer_leaves_nothing_that_looks_finished(tmp_path: Path) -> None:
    script = (
        "import sys, time; from didi_cli.store import Store\n"
        "with Store(sys.argv[1]).draft('dataset', 'slow') as d:\n"
        "    (d.dir / 'part.bin').write_bytes(b'0' * 1000)\n"
        "    print('writing', flush=True); time.sleep(60)\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", script, str(tmp_path)], stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout is not None and proc.stdout.readline().strip() == "writing"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    store = Store(tmp_path)
    assert store.list() == [] and store.versions("dataset", "slow") == []
    assert not (tmp_path / "dataset" / "slow").exists() or not any(
        (tmp_path / "dataset" / "slow").iterdir()
    )
    assert store.clean_staging() == 1  # the dead writer's draft is swept away


def test_manifest_is_plain_json_with_required_fields(tmp_path: Path) -> None:
    store = Store(tmp_path)
    _publish(store, "toy")
    data = json.loads((tmp_path / "dataset" / "toy" / "v1" / MANIFEST).read_text())
    for key in (
        "kind",
        "name",
        "version",
        "created",
        "didi_version",
        "config",
        "parents",
        "files",
        "metrics",
    ):
        assert key in data


def _rewrite_manifest(path: Path, **changes: object) -> None:
    manifest = json.loads((path / MANIFEST).read_text())
    (path / MANIFEST).write_text(json.dumps({**manifest, **changes}))


@pytest.mark.parametrize(
    "changes",
    [{"name": "../../victim"}, {"name": "other"}, {"kind": "prior"}, {"version": 2},
     {"version": 0}, {"name": "x" * 101}, {"files": {"../../etc/passwd": {"sha256": "0",
                                                                          "bytes": 1}}}],
    ids=["name escapes", "other name", "other kind", "other version", "version 0", "too long",
         "file outside"],
)  # fmt: skip
def test_a_manifest_that_disagrees_with_its_place_is_damaged(
    tmp_path: Path, changes: dict[str, object]
) -> None:
    store = Store(tmp_path)
    _publish(store, "toy")
    path = tmp_path / "dataset" / "toy" / "v1"
    _rewrite_manifest(path, **changes)
    with pytest.raises(StoreError, match="is damaged"):
        store.resolve("dataset/toy")
    with pytest.raises(StoreError, match="is damaged"):
        store.resolve(str(path))  # the same through a path reference


def test_references_and_kinds_never_leave_the_root(tmp_path: Path) -> None:
    outside = tmp_path / "escape"
    outside.mkdir()
    store = Store(tmp_path / "store")
    for ref in ("../escape", "../escape@v1", "dataset/..", ".runs/x"):
        with pytest.raises(UsageError):
            store.resolve(ref)
    with pytest.raises(UsageError, match="invalid artifact kind"):
        store.list("../escape")
    with pytest.raises(UsageError, match="leads outside the store"):
        store.inside("..", "escape")


def test_files_are_checked_when_consumed_and_the_check_is_remembered(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import didi_cli.store as store_module

    store = Store(tmp_path)
    _publish(store, "toy", "payload")
    hashed: list[Path] = []
    real = store_module.sha256_file

    def counting(path: Path, chunk: int = 1 << 20) -> str:
        hashed.append(path)
        return real(path, chunk)

    monkeypatch.setattr(store_module, "sha256_file", counting)
    artifact = store.resolve("dataset/toy")
    assert artifact.file("data.txt").read_text() == "payload"
    assert artifact.file("data.txt") and store.resolve("dataset/toy").file("data.txt")
    assert len(hashed) == 1  # checked once, then known good by size and mtime
    path = artifact.path / "data.txt"
    path.write_text("PAYLOAD")  # same size, new bytes, new mtime
    with pytest.raises(IntegrityError, match="does not match its sha256"):
        artifact.file("data.txt")
    path.write_text("longer payload")
    with pytest.raises(IntegrityError):
        artifact.file("data.txt")
    path.unlink()
    with pytest.raises(StoreError, match=r"'data\.txt' is missing"):
        artifact.file("data.txt")


def test_one_damaged_manifest_does_not_hide_the_rest(tmp_path: Path) -> None:
    store = Store(tmp_path)
    _publish(store, "good")
    _publish(store, "bad")
    (tmp_path / "dataset" / "bad" / "v1" / MANIFEST).write_text("{cut")
    manifests, damaged = store.scan()
    assert [m.ref for m in manifests] == ["dataset/good@v1"]
    assert len(damaged) == 1 and "dataset/bad/v1" in damaged[0].one_line()


@pytest.mark.parametrize(
    ("errno_", "needle"),
    [(errno.ENOSPC, "no space left"), (errno.EDQUOT, "no space left"),
     (errno.EFBIG, "size limit"), (errno.EROFS, "cannot write"), (errno.EACCES, "cannot write")],
)  # fmt: skip
def test_a_write_that_fails_for_space_or_permission_is_a_store_error(
    tmp_path: Path, errno_: int, needle: str
) -> None:
    store = Store(tmp_path)
    with pytest.raises(StoreError, match=needle), store.draft("dataset", "toy") as draft:
        (draft.dir / "data.txt").write_text("x")
        raise RuntimeError("a library's wrapper") from OSError(errno_, os.strerror(errno_))
    assert store.list() == [] and list((tmp_path / ".staging").iterdir()) == []
