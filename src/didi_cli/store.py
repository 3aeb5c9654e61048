"""The artifact store: versioned ``kind/name@vN`` directories with a manifest each.

Layout under the root::

    <kind>/<name>/v<N>/manifest.json   # written last; its presence means "finished"
    <kind>/<name>/v<N>/<files>
    .staging/<id>/                     # drafts in progress; never read as artifacts
    .downloads/                        # download cache (see didi_cli.data.download)

Publishing writes a draft under ``.staging`` and renames it into place. A directory
rename is atomic and fails when the target exists and is non-empty, so two writers
racing for ``vN`` both succeed: the loser retries with ``vN+1``.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import shutil
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from didi_cli import __version__
from didi_cli.errors import StoreError, UsageError

MANIFEST = "manifest.json"
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
_REF = re.compile(r"^(?P<kind>[^/@]+)/(?P<name>[^/@]+)(?:@v(?P<version>\d+))?$")


def default_root() -> Path:
    return Path(os.environ.get("DIDI_STORE") or "artifacts")


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        while block := f.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def sha256_tree(path: Path) -> str:
    """A digest of a file, or of a directory's relative paths and file contents."""
    if path.is_file():
        return sha256_file(path)
    digest = hashlib.sha256()
    for file in sorted(p for p in path.rglob("*") if p.is_file()):
        digest.update(file.relative_to(path).as_posix().encode() + b"\0")
        digest.update(sha256_file(file).encode())
    return digest.hexdigest()


class FileEntry(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    sha256: str
    bytes: int


class Parent(BaseModel):
    """What an artifact was made from: a store reference, URL or path, and its digest."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    ref: str
    sha256: str
    role: str = "input"


class Manifest(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    kind: str
    name: str
    version: int
    created: str
    didi_version: str
    config: dict[str, Any] = Field(default_factory=dict)
    parents: list[Parent] = Field(default_factory=list)
    files: dict[str, FileEntry] = Field(default_factory=dict)
    metrics: dict[str, float] = Field(default_factory=dict)
    info: dict[str, Any] = Field(default_factory=dict)

    @property
    def ref(self) -> str:
        return f"{self.kind}/{self.name}@v{self.version}"


@dataclass(frozen=True)
class Artifact:
    path: Path
    manifest: Manifest

    @property
    def ref(self) -> str:
        return self.manifest.ref

    def has_file(self, name: str) -> bool:
        return name in self.manifest.files

    def file(self, name: str) -> Path:
        if name not in self.manifest.files:
            raise StoreError(
                f"{self.ref} has no file '{name}'",
                hint=f"it holds: {', '.join(self.manifest.files)}",
            )
        return self.path / name

    def as_parent(self, role: str) -> Parent:
        """How a child records this artifact: its reference and the digest of its manifest
        (which pins every file)."""
        return Parent(ref=self.ref, sha256=sha256_file(self.path / MANIFEST), role=role)

    def verify(self) -> None:
        """Raises StoreError when a file is missing or differs from its recorded digest."""
        for name, entry in self.manifest.files.items():
            path = self.path / name
            if not path.is_file():
                raise StoreError(
                    f"{self.ref} is damaged: '{name}' is missing", hint="fetch or train it again"
                )
            if sha256_file(path) != entry.sha256:
                raise StoreError(
                    f"{self.ref} is damaged: '{name}' does not match its sha256",
                    hint="fetch or train it again",
                )


@dataclass
class Draft:
    """An artifact being written. Put files in ``dir``; fill the fields; the store publishes."""

    kind: str
    name: str
    dir: Path
    config: dict[str, Any] = field(default_factory=dict)
    parents: list[Parent] = field(default_factory=list)
    metrics: dict[str, float] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)
    artifact: Artifact | None = None


def check_name(name: str, what: str = "name") -> str:
    if not _NAME.match(name):
        raise UsageError(
            f"invalid artifact {what} '{name}'",
            hint="use letters, digits, '.', '_' and '-', starting with a letter or digit",
        )
    return name


class Store:
    def __init__(self, root: Path | str | None = None) -> None:
        self.root = Path(root) if root is not None else default_root()

    @property
    def downloads(self) -> Path:
        return self.root / ".downloads"

    # ---- reading -------------------------------------------------------------------
    def versions(self, kind: str, name: str) -> list[int]:
        base = self.root / kind / name
        if not base.is_dir():
            return []
        found = []
        for child in base.iterdir():
            if (
                child.name.startswith("v")
                and child.name[1:].isdigit()
                and (child / MANIFEST).is_file()
            ):
                found.append(int(child.name[1:]))
        return sorted(found)

    def resolve(self, ref: str) -> Artifact:
        """``kind/name``, ``kind/name@vN`` or a path to an artifact directory."""
        path = Path(ref)
        if (path / MANIFEST).is_file():
            return load_artifact(path)
        match = _REF.match(ref)
        if not match:
            raise UsageError(
                f"'{ref}' is not an artifact reference",
                hint="write kind/name, kind/name@vN, or the path of an artifact directory",
            )
        kind, name = match["kind"], match["name"]
        versions = self.versions(kind, name)
        if not versions:
            known = sorted({m.name for m in self.list(kind)})
            hint = (
                f"known {kind} artifacts: {', '.join(known)}"
                if known
                else f"none of kind '{kind}' yet"
            )
            raise StoreError(f"no artifact {kind}/{name} in store {self.root}", hint=hint)
        version = int(match["version"]) if match["version"] else versions[-1]
        if version not in versions:
            raise StoreError(
                f"{kind}/{name} has no version v{version}",
                hint=f"available: {', '.join(f'v{v}' for v in versions)}",
            )
        return load_artifact(self.root / kind / name / f"v{version}")

    def list(self, kind: str | None = None) -> list[Manifest]:
        if not self.root.is_dir():
            return []
        kinds = (
            [kind]
            if kind
            else sorted(p.name for p in self.root.iterdir() if not p.name.startswith("."))
        )
        out = []
        for k in kinds:
            base = self.root / k
            if not base.is_dir():
                continue
            for name_dir in sorted(p for p in base.iterdir() if p.is_dir()):
                for version in self.versions(k, name_dir.name):
                    out.append(load_artifact(name_dir / f"v{version}").manifest)
        return out

    # ---- writing -------------------------------------------------------------------
    @contextmanager
    def draft(self, kind: str, name: str) -> Iterator[Draft]:
        """Yields a Draft; on normal exit publishes it as the next version, else discards it."""
        check_name(kind, "kind")
        check_name(name)
        self.clean_staging()
        staging = self.root / ".staging" / f"{os.getpid()}-{kind}-{name}-{uuid.uuid4().hex[:8]}"
        staging.mkdir(parents=True)
        draft = Draft(kind=kind, name=name, dir=staging)
        try:
            yield draft
            draft.artifact = self._publish(draft)
        finally:
            shutil.rmtree(staging, ignore_errors=True)

    def _publish(self, draft: Draft) -> Artifact:
        files = {
            p.relative_to(draft.dir).as_posix(): FileEntry(
                sha256=sha256_file(p), bytes=p.stat().st_size
            )
            for p in sorted(draft.dir.rglob("*"))
            if p.is_file()
        }
        base = self.root / draft.kind / draft.name
        base.mkdir(parents=True, exist_ok=True)
        version = (self.versions(draft.kind, draft.name) or [0])[-1] + 1
        while True:
            manifest = Manifest(
                kind=draft.kind,
                name=draft.name,
                version=version,
                created=datetime.now(UTC).isoformat(timespec="seconds"),
                didi_version=__version__,
                config=draft.config,
                parents=draft.parents,
                files=files,
                metrics=draft.metrics,
                info=draft.info,
            )
            _write_json(draft.dir / MANIFEST, manifest.model_dump(mode="json"))
            target = base / f"v{version}"
            try:
                os.rename(draft.dir, target)
            except OSError as exc:
                if exc.errno in (errno.EEXIST, errno.ENOTEMPTY):
                    version += 1  # another writer took this version first
                    continue
                raise
            return Artifact(path=target, manifest=manifest)

    def clean_staging(self) -> int:
        """Removes drafts whose writing process is gone (killed mid-write); returns how many."""
        staging = self.root / ".staging"
        if not staging.is_dir():
            return 0
        removed = 0
        for child in staging.iterdir():
            pid = child.name.split("-", 1)[0]
            if pid.isdigit() and _alive(int(pid)):
                continue
            shutil.rmtree(child, ignore_errors=True)
            removed += 1
        return removed


def load_artifact(path: Path) -> Artifact:
    manifest_path = path / MANIFEST
    try:
        manifest = Manifest.model_validate_json(manifest_path.read_text())
    except FileNotFoundError:
        raise StoreError(
            f"{path} is not an artifact (no {MANIFEST})", hint="check the path"
        ) from None
    except ValueError as exc:
        raise StoreError(
            f"{manifest_path} is damaged ({str(exc).splitlines()[0]})",
            hint="fetch or train it again",
        ) from None
    return Artifact(path=path, manifest=manifest)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)
