"""HTTP(S) downloads that resume, verify and never leave a half file under the final name,
and Hugging Face Hub snapshots.

Bytes go to ``<name>.part``; a later call resumes it with a Range request. Only a file
whose sha256 matches is renamed to ``<name>``. Entries without a known sha256 record the
digest of their first download (trust on first use) in ``sha256.json`` beside the files,
and later downloads are checked against it.

Hub datasets go through ``huggingface_hub`` (imported only then) into its own cache
(``HF_HOME``), which LeRobot shares: files already there are not downloaded again.
"""

from __future__ import annotations

import http.client
import json
import os
import re
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from didi_cli.errors import IntegrityError, NetworkError, UsageError, first_line
from didi_cli.store import sha256_file

Progress = Callable[[int, int | None], None]  # (bytes so far, total bytes or None)
CHUNK = 1 << 16
TIMEOUT_S = 30.0


@dataclass(frozen=True)
class Downloaded:
    path: Path
    sha256: str
    recorded: bool  # True when the digest was unknown and has just been recorded


def _known_hashes(folder: Path) -> dict[str, str]:
    path = folder / "sha256.json"
    if not path.is_file():
        return {}
    data = json.loads(path.read_text())
    return {str(k): str(v) for k, v in data.items()}


def _record_hash(folder: Path, url: str, digest: str) -> None:
    hashes = _known_hashes(folder)
    hashes[url] = digest
    tmp = folder / "sha256.json.tmp"
    tmp.write_text(json.dumps(hashes, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, folder / "sha256.json")


def download(
    url: str,
    folder: Path,
    *,
    filename: str,
    sha256: str = "",
    from_hint: str,
    progress: Progress | None = None,
) -> Downloaded:
    """Downloads ``url`` into ``folder/filename`` (resuming), verified against ``sha256``.

    ``from_hint`` is the command that imports a local copy instead; it is named in the
    error when the host cannot be reached.
    """
    folder.mkdir(parents=True, exist_ok=True)
    expected = sha256 or _known_hashes(folder).get(url, "")
    final = folder / filename
    if final.is_file() and expected and sha256_file(final) == expected:
        return Downloaded(path=final, sha256=expected, recorded=False)
    part = folder / f"{filename}.part"
    _fetch_to_part(url, part, from_hint=from_hint, progress=progress)
    digest = sha256_file(part)
    if expected and digest != expected:
        part.unlink()
        raise IntegrityError(
            f"checksum mismatch for {url}: expected sha256 {expected[:16]}..., "
            f"got {digest[:16]}...",
            hint="the damaged download was removed; run the command again, or import a "
            "verified copy with --from PATH",
        )
    os.replace(part, final)
    recorded = not expected
    if recorded:
        _record_hash(folder, url, digest)
    return Downloaded(path=final, sha256=digest, recorded=recorded)


def _fetch_to_part(url: str, part: Path, *, from_hint: str, progress: Progress | None) -> None:
    have = part.stat().st_size if part.exists() else 0
    request = urllib.request.Request(url, headers={"User-Agent": "didi"})
    if have:
        request.add_header("Range", f"bytes={have}-")
    try:
        response = urllib.request.urlopen(request, timeout=TIMEOUT_S)
    except urllib.error.HTTPError as exc:
        if exc.code == 416 and have:
            return  # the part already holds the whole file; the checksum decides
        raise NetworkError(f"{url} answered HTTP {exc.code} {exc.reason}", hint=from_hint) from None
    except OSError as exc:  # URLError, timeouts and refused connections are all OSError
        reason = getattr(exc, "reason", exc)
        raise NetworkError(f"cannot reach {_host(url)} ({reason})", hint=from_hint) from None
    with response:
        resumed = have and response.status == 206
        mode = "ab" if resumed else "wb"
        done = have if resumed else 0
        length = response.headers.get("Content-Length")
        total = done + int(length) if length is not None else None
        try:
            with part.open(mode) as f:
                while block := response.read(CHUNK):
                    f.write(block)
                    done += len(block)
                    if progress:
                        progress(done, total)
        except (http.client.IncompleteRead, OSError) as exc:
            raise NetworkError(
                f"download of {url} was cut after {done} bytes ({type(exc).__name__})",
                hint="run the command again to resume, or " + from_hint,
            ) from None
    if total is not None and done < total:
        raise NetworkError(
            f"download of {url} was cut after {done} of {total} bytes",
            hint="run the command again to resume, or " + from_hint,
        )


def _host(url: str) -> str:
    return urllib.parse.urlparse(url).netloc or url


@dataclass(frozen=True)
class HubSnapshot:
    path: Path  # the snapshot directory in the Hugging Face cache
    commit: str  # the commit it holds, or the revision asked for where the path hides it


def hub_snapshot(
    repo_id: str, *, revision: str | None, patterns: list[str], from_hint: str
) -> HubSnapshot:
    """The files of Hub dataset ``repo_id`` that match ``patterns`` (and no others),
    downloaded into the Hugging Face cache, or found there.

    ``from_hint`` says how to import a copy fetched some other way; it is named in the
    error when the Hub cannot be reached.
    """
    try:
        import huggingface_hub
        from huggingface_hub import errors
    except ImportError:
        raise UsageError(
            f"fetching {repo_id} from the Hugging Face Hub needs huggingface_hub, "
            "which is not installed",
            hint='pip install "didi-cli[lerobot]"',
        ) from None
    try:
        path = huggingface_hub.snapshot_download(
            repo_id, repo_type="dataset", revision=revision, allow_patterns=patterns
        )
    except errors.RevisionNotFoundError:
        raise UsageError(
            f"the Hub dataset {repo_id} has no revision '{revision}'",
            hint="name a branch, tag or commit it has with --set revision=...",
        ) from None
    except errors.GatedRepoError:
        raise NetworkError(
            f"the Hub dataset {repo_id} is gated",
            hint="accept its terms on huggingface.co and log in with `hf auth login`",
        ) from None
    except errors.RepositoryNotFoundError:
        raise UsageError(
            f"unknown dataset '{repo_id}': not in datasets.toml, nor a dataset on the "
            "Hugging Face Hub",
            hint="check the name (a private dataset needs `hf auth login`; a Minari id "
            "needs `minari download ID` first)",
        ) from None
    except errors.HFValidationError as exc:
        raise UsageError(
            f"'{repo_id}' is not a Hub dataset id ({first_line(exc)})",
            hint="write it as OWNER/NAME, or see `didi fetch-data --list`",
        ) from None
    except OSError as exc:  # offline, refused, timed out, 5xx: all OSError in huggingface_hub
        reason = first_line(exc).removeprefix("Got: ")
        raise NetworkError(
            f"cannot reach the Hugging Face Hub for {repo_id} ({reason})", hint=from_hint
        ) from None
    found = Path(str(path))
    commit = found.name if re.fullmatch(r"[0-9a-f]{40}", found.name) else revision or "main"
    return HubSnapshot(path=found, commit=commit)
