"""The artifact store: versioned ``kind/name@vN`` directories with a manifest each.

Layout under the root::

    <kind>/<name>/v<N>/manifest.json   # written last; its presence means "finished"
    <kind>/<name>/v<N>/<files>
    .staging/<id>/                     # drafts in progress; never read as artifacts
    .downloads/                        # download cache (see didi_cli.data.download)

Publishing writes a draft under ``.staging`` and renames it into place. A directory
rename is atomic and fails when the target exists and is non-empty, so two writers
racing for ``vN`` both succeed: the loser retries with ``vN+1``.

Nothing the store computes leaves its root: every kind and name is checked before it
becomes a path (whether it came from the command line, a config or a manifest), and a
manifest that disagrees with the place it sits in is a damaged artifact. A file an
artifact hands to a consumer is checked against its recorded digest; the result is
remembered by size and modification time (``DIDI_CACHE``, else the user's cache
directory), so a file is hashed once, not on every use.
"""

from __future__ import annotations

import builtins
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

from pydantic import BaseModel, ConfigDict, Field, field_validator

from didi_cli.errors import IntegrityError, StoreError, UsageError
from didi_cli.version import __version__

MANIFEST = "manifest.json"
NAME_MAX = 100  # characters; run, lock and staging names add about 30 to a name
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
_REF = re.compile(r"^(?P<kind>[^/@]+)/(?P<name>[^/@]+)(?:@v(?P<version>\d+))?$")
_OUT_OF_SPACE = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)
_NOT_WRITABLE = (errno.EACCES, errno.EPERM, errno.EROFS)


def default_root() -> Path:
    return Path(os.environ.get("DIDI_STORE") or "artifacts")


def cache_root() -> Path:
    """Where didi remembers what it has already checked (never inside a store)."""
    if os.environ.get("DIDI_CACHE"):
        return Path(os.environ["DIDI_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "didi"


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
    version: int = Field(ge=1)
    created: str
    didi_version: str
    config: dict[str, Any] = Field(default_factory=dict)
    parents: list[Parent] = Field(default_factory=list)
    files: dict[str, FileEntry] = Field(default_factory=dict)
    metrics: dict[str, float] = Field(default_factory=dict)
    info: dict[str, Any] = Field(default_factory=dict)

    @field_validator("kind", "name")
    @classmethod
    def _a_name(cls, value: str) -> str:
        if not valid_name(value):
            raise ValueError(f"'{value[:NAME_MAX]}' is not a valid artifact kind or name")
        return value

    @field_validator("files")
    @classmethod
    def _inside(cls, files: dict[str, FileEntry]) -> dict[str, FileEntry]:
        for name in files:
            parts = Path(name).parts
            if not parts or Path(name).is_absolute() or ".." in parts:
                raise ValueError(f"file '{name}' lies outside the artifact")
        return files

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

    @property
    def metrics(self) -> dict[str, float]:
        return self.manifest.metrics

    def has_file(self, name: str) -> bool:
        return name in self.manifest.files

    def file(self, name: str) -> Path:
        """The path of one of the artifact's files, checked against its recorded digest."""
        if name not in self.manifest.files:
            raise StoreError(
                f"{self.ref} has no file '{name}'",
                hint=f"it holds: {', '.join(self.manifest.files)}",
            )
        path = self.path / name
        self._check(name, path, cached=True)
        return path

    def as_parent(self, role: str) -> Parent:
        """How a child records this artifact: its reference and the digest of its manifest
        (which pins every file)."""
        return Parent(ref=self.ref, sha256=sha256_file(self.path / MANIFEST), role=role)

    def verify(self) -> None:
        """Hashes every file again: StoreError when one is missing, IntegrityError when one
        differs from its recorded digest."""
        for name in self.manifest.files:
            self._check(name, self.path / name, cached=False)

    def _check(self, name: str, path: Path, *, cached: bool) -> None:
        entry = self.manifest.files[name]
        try:
            stat = path.stat()
        except FileNotFoundError:
            raise StoreError(
                f"{self.ref} is damaged: '{name}' is missing", hint="fetch or train it again"
            ) from None
        if not path.is_file():
            raise StoreError(
                f"{self.ref} is damaged: '{name}' is not a file", hint="fetch or train it again"
            )
        if stat.st_size == entry.bytes and cached and _known_good(path, stat, entry.sha256):
            return
        try:
            digest = sha256_file(path) if stat.st_size == entry.bytes else ""
        except PermissionError:
            raise StoreError(
                f"{self.ref}: '{name}' is not readable (permission denied)",
                hint="fix the file's permissions",
            ) from None
        if digest != entry.sha256:
            raise IntegrityError(
                f"{self.ref} is damaged: '{name}' does not match its sha256",
                hint="fetch or train it again",
            )
        _remember_good(path, stat, entry.sha256)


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


def valid_name(name: object) -> bool:
    return isinstance(name, str) and len(name) <= NAME_MAX and bool(_NAME.match(name))


def check_name(name: str, what: str = "name") -> str:
    """``name`` when it is a safe artifact kind or name (no path separators, no leading
    dot, at most NAME_MAX characters), else a usage error."""
    if not valid_name(name):
        shown = name if len(name) <= 2 * NAME_MAX else name[: 2 * NAME_MAX] + "..."
        raise UsageError(
            f"invalid artifact {what} '{shown}'",
            hint=f"use up to {NAME_MAX} letters, digits, '.', '_' and '-', "
            "starting with a letter or digit",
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
        base = self.inside(check_name(kind, "kind"), check_name(name))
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

    def inside(self, *parts: str) -> Path:
        """``root/parts...``, refusing a path that would leave the root."""
        path = self.root.joinpath(*parts)
        # lexical, not resolve(): a store may hold symlinked kind directories on purpose
        root = Path(os.path.abspath(self.root))
        resolved = Path(os.path.abspath(path))
        if resolved != root and root not in resolved.parents:
            raise UsageError(
                f"'{'/'.join(parts)}' leads outside the store {self.root}",
                hint="use an artifact kind and name, not a path",
            )
        return path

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
        kind, name = check_name(match["kind"], "kind"), check_name(match["name"])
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
        """The manifests of every artifact (of ``kind``) that loads; see ``scan``."""
        return self.scan(kind)[0]

    def scan(
        self, kind: str | None = None
    ) -> tuple[builtins.list[Manifest], builtins.list[StoreError]]:
        """Every artifact's manifest, and an error for each one that is damaged."""
        if kind is not None:
            check_name(kind, "kind")
        if not self.root.is_dir():
            return [], []
        kinds = (
            [check_name(kind, "kind")]
            if kind
            else sorted(p.name for p in self.root.iterdir() if valid_name(p.name))
        )
        out, damaged = [], []
        for k in kinds:
            base = self.root / k
            if not base.is_dir():
                continue
            for name_dir in sorted(p for p in base.iterdir() if p.is_dir()):
                if not valid_name(name_dir.name):
                    continue
                for version in self.versions(k, name_dir.name):
                    try:
                        out.append(load_artifact(name_dir / f"v{version}").manifest)
                    except StoreError as exc:
                        damaged.append(exc)
        return out, damaged

    # ---- writing -------------------------------------------------------------------
    @contextmanager
    def draft(self, kind: str, name: str) -> Iterator[Draft]:
        """Yields a Draft; on normal exit publishes it as the next version, else discards it."""
        check_name(kind, "kind")
        check_name(name)
        with writing(self.root):
            self.clean_staging()
            staging = self.root / ".staging" / f"{os.getpid()}-{kind}-{name}-{uuid.uuid4().hex[:8]}"
            staging.mkdir(parents=True)
        draft = Draft(kind=kind, name=name, dir=staging)
        try:
            with writing(self.root):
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
        base = self.inside(draft.kind, draft.name)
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
    """The artifact in directory ``path``; a StoreError when its manifest is missing,
    unreadable, invalid, or names another place than ``<kind>/<name>/v<version>``."""
    manifest_path = path / MANIFEST
    try:
        manifest = Manifest.model_validate_json(manifest_path.read_bytes())
    except FileNotFoundError:
        raise StoreError(
            f"{path} is not an artifact (no {MANIFEST})", hint="check the path"
        ) from None
    except PermissionError:
        raise StoreError(
            f"{manifest_path} is not readable (permission denied)",
            hint="fix the file's permissions",
        ) from None
    except ValueError as exc:
        detail = _validation_detail(exc)
        raise StoreError(
            f"{manifest_path} is damaged ({detail})", hint="fetch or train it again"
        ) from None
    where = Path(os.path.abspath(path)).parts[-3:]
    expected = (manifest.kind, manifest.name, f"v{manifest.version}")
    if tuple(where) != expected:
        raise StoreError(
            f"{manifest_path} is damaged: it describes {manifest.ref} but sits at "
            f"{'/'.join(where)}",
            hint=f"keep artifact directories at <store>/{'/'.join(expected)}",
        )
    return Artifact(path=path, manifest=manifest)


def _validation_detail(exc: ValueError) -> str:
    errors = getattr(exc, "errors", None)
    if callable(errors):
        first = errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())) or "manifest"
        return f"{where}: {first.get('msg', 'invalid')}"[:300]
    return str(exc).splitlines()[0][:300] if str(exc) else type(exc).__name__


def os_error_in(exc: BaseException) -> OSError | None:
    """The OSError behind ``exc``, following its causes (libraries such as h5py and torch
    wrap the errors of the file writes they make)."""
    seen: set[int] = set()
    current: BaseException | None = exc
    while current is not None and id(current) not in seen:
        if isinstance(current, OSError) and current.errno is not None:
            return current
        seen.add(id(current))
        current = current.__cause__ or current.__context__
    return None


def write_failure(exc: BaseException, where: Path) -> StoreError | None:
    """A one-line StoreError for a write that failed for lack of space or permission."""
    os_error = os_error_in(exc)
    if os_error is None:
        return None
    if os_error.errno == errno.EFBIG:
        return StoreError(
            f"a file under {where} reached the size limit for files (File too large)",
            hint="raise the limit (ulimit -f) and run the command again",
        )
    if os_error.errno in _OUT_OF_SPACE:
        try:
            free = f"{shutil.disk_usage(where).free / 1e6:.0f} MB free"
        except OSError:
            free = "free space unknown"
        return StoreError(
            f"no space left to write to {where} ({os.strerror(os_error.errno)}; {free})",
            hint="free some space and run the command again",
        )
    if os_error.errno in _NOT_WRITABLE:
        return StoreError(
            f"cannot write to {where} ({os.strerror(os_error.errno)})",
            hint="use a store you may write to (--store DIR or DIDI_STORE)",
        )
    return None


@contextmanager
def writing(where: Path) -> Iterator[None]:
    """Turns a failed write under ``where`` (full disk, read-only store) into a StoreError."""
    try:
        yield
    except StoreError:
        raise
    except (OSError, RuntimeError, SystemError, ValueError) as exc:
        failure = write_failure(exc, where)
        if failure is None:
            raise
        raise failure from None


def _cache_file(path: Path) -> Path:
    key = hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:40]
    return cache_root() / "verified" / key


def _known_good(path: Path, stat: os.stat_result, sha256: str) -> bool:
    try:
        seen = json.loads(_cache_file(path).read_text())
    except (OSError, ValueError):
        return False
    return bool(seen == [stat.st_size, stat.st_mtime_ns, sha256])


def _remember_good(path: Path, stat: os.stat_result, sha256: str) -> None:
    """Best effort: a cache that cannot be written only means hashing again next time."""
    target = _cache_file(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.with_name(f"{target.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps([stat.st_size, stat.st_mtime_ns, sha256]))
        os.replace(tmp, target)
    except OSError:
        pass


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
