"""What an export directory is, and the Hugging Face Hub, where such directories are shared.

``didi export`` writes the weights of one module (``model.safetensors``, ``model.pt`` or
``model.onnx``), a ``config.json`` that describes them (its ``kind`` marks the directory as
didi's, ``files`` records the weights' digest) and a model card, ``README.md``. A
safetensors export pushed to a Hub model repository loads back from
``hf://owner/name[@revision]``; huggingface_hub is imported only then (the ``hub`` extra).
"""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path
from typing import Any, Literal

from didi_cli.errors import IntegrityError, NetworkError, StoreError, UsageError, first_line
from didi_cli.store import MANIFEST, sha256_file
from didi_cli.version import __version__

Format = Literal["safetensors", "torchscript", "onnx"]
FORMATS: tuple[Format, ...] = ("safetensors", "torchscript", "onnx")
CONFIG_FILE = "config.json"
CARD_FILE = "README.md"
WEIGHTS_FILE: dict[Format, str] = {
    "safetensors": "model.safetensors",
    "torchscript": "model.pt",
    "onnx": "model.onnx",
}
EXPORT_KIND = "didi-skills-export"  # config.json's "kind": what marks a directory as ours
EXPORT_VERSION = 1
HUB_PREFIX = "hf://"


def needs_package(fmt: Format) -> None:
    """A one-line error naming the extra when ``fmt``'s packages are missing."""
    wanted = {
        "safetensors": ["safetensors"],
        "torchscript": [],
        "onnx": ["onnx", "onnxscript", "onnxruntime"],
    }[fmt]
    missing = [name for name in wanted if importlib.util.find_spec(name) is None]
    if missing:
        raise UsageError(
            f"the {fmt} export needs {', '.join(missing)}, which is not installed",
            hint='pip install "didi-cli[export]"',
        )


# ---- reading -----------------------------------------------------------------------------
def is_export(path: Path) -> bool:
    """Whether ``path`` is a directory didi export wrote (config.json, not a manifest)."""
    return (path / CONFIG_FILE).is_file() and not (path / MANIFEST).is_file()


def read_config(folder: Path) -> dict[str, Any]:
    """An export's config.json, checked to be one didi wrote."""
    path = folder / CONFIG_FILE
    try:
        config = json.loads(path.read_text())
    except FileNotFoundError:
        raise StoreError(f"{folder} holds no {CONFIG_FILE}", hint="pass a didi export") from None
    except (OSError, ValueError) as exc:
        raise StoreError(
            f"{path} is not readable ({first_line(exc)[:200]})", hint="export the skills again"
        ) from None
    if not isinstance(config, dict) or config.get("kind") != EXPORT_KIND:
        raise StoreError(
            f"{path} is not the config of a didi export",
            hint="pass a directory written by didi export",
        ) from None
    version = config.get("export_version")
    if not isinstance(version, int):
        raise StoreError(f"{path} is damaged: it has no export_version", hint="export it again")
    if version > EXPORT_VERSION:
        raise StoreError(
            f"{folder} was exported by a newer didi ({config.get('didi_version')})",
            hint="upgrade didi-cli",
        )
    return config


def check_files(folder: Path, config: dict[str, Any]) -> Path:
    """The weights file, checked against the digest config.json records."""
    name = str(config.get("weights", ""))
    files = config.get("files")
    entry = files.get(name) if isinstance(files, dict) else None
    path = folder / name
    if not name or entry is None or not path.is_file():
        raise StoreError(
            f"{folder} is damaged: its weights '{name}' are missing",
            hint="export or download it again",
        )
    if not isinstance(entry, dict) or sha256_file(path) != entry.get("sha256"):
        raise IntegrityError(
            f"{path} does not match the sha256 config.json records",
            hint="export or download it again",
        )
    return path


# ---- the Hugging Face Hub ----------------------------------------------------------------
_REPO_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*/[A-Za-z0-9][A-Za-z0-9._-]*$")


def check_repo_id(repo_id: str) -> str:
    if len(repo_id) > 96 or not _REPO_ID.match(repo_id) or ".." in repo_id:
        raise UsageError(f"'{repo_id[:120]}' is not a Hub repository id", hint="write owner/name")
    return repo_id


def hub_client() -> Any:
    try:
        import huggingface_hub
    except ImportError:
        raise UsageError(
            "the Hugging Face Hub needs huggingface_hub, which is not installed",
            hint='pip install "didi-cli[hub]"',
        ) from None
    return huggingface_hub


def push_to_hub(folder: Path, repo_id: str, *, private: bool = False) -> str:
    """Uploads an export directory to the model repository ``repo_id`` (created if
    missing); returns the repository's URL."""
    hub = hub_client()
    check_repo_id(repo_id)
    api = hub.HfApi()
    try:
        url = api.create_repo(repo_id, private=private, exist_ok=True)
        api.upload_folder(  # the export's own files only: --out may hold anything else
            repo_id=repo_id,
            folder_path=str(folder),
            allow_patterns=[CONFIG_FILE, CARD_FILE, WEIGHTS_FILE["safetensors"]],
            commit_message=f"didi export ({__version__})",
        )
    except Exception as exc:  # the client raises HTTP, auth and transport errors of its own
        raise NetworkError(
            f"could not push to the Hub repository {repo_id}: {type(exc).__name__}: "
            f"{first_line(exc)[:200]}",
            hint="check the network and your token (hf auth login)",
        ) from None
    return str(url)


def pull_from_hub(ref: str) -> Path:
    """``hf://owner/name[@revision]``: the export's files, downloaded (or cached) by
    huggingface_hub; the local directory."""
    spec = ref[len(HUB_PREFIX) :]
    repo_id, _, revision = spec.partition("@")
    check_repo_id(repo_id)
    hub = hub_client()
    try:
        local = hub.snapshot_download(
            repo_id=repo_id,
            revision=revision or None,
            allow_patterns=[CONFIG_FILE, CARD_FILE, WEIGHTS_FILE["safetensors"]],
        )
    except Exception as exc:
        utils = importlib.import_module("huggingface_hub.utils")  # the errors' home since 0.20
        missing = isinstance(exc, utils.RepositoryNotFoundError | utils.RevisionNotFoundError)
        error = StoreError if missing else NetworkError
        raise error(
            f"could not download {ref}: {type(exc).__name__}: {first_line(exc)[:200]}",
            hint="check the repository id, the network, and your token for a private one",
        ) from None
    return Path(local)
