"""The dataset registry: ``datasets.toml`` names every dataset didi can fetch by name."""

from __future__ import annotations

import os
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from didi_cli.errors import DataError, UsageError
from didi_cli.store import valid_name

Format = Literal["zarr", "d4rl", "minari", "lerobot", "generated"]
HUB_SCHEME = "hf://datasets/"  # a url of this scheme names a Hugging Face Hub dataset
MINARI_SCHEME = "minari://"  # names a Minari dataset, found in the Minari root


class DatasetEntry(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    description: str
    format: Format
    env: str | None = None
    url: str | None = None
    sha256: str = ""
    member: str | None = None
    # a copy inside the package (didi_cli/data/bundled/), used unless --from or --download
    bundled: str | None = None
    generator: str | None = None
    params: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _source(self) -> DatasetEntry:
        if self.format == "generated" and not self.generator:
            raise ValueError("a generated dataset needs 'generator'")
        if self.format != "generated" and not self.url:
            raise ValueError("a downloaded dataset needs 'url'")
        if self.format == "lerobot" and not str(self.url).startswith(HUB_SCHEME):
            raise ValueError(f"a lerobot dataset's url is {HUB_SCHEME}OWNER/NAME")
        if str(self.url).startswith(MINARI_SCHEME) and self.format != "minari":
            raise ValueError(f"a {MINARI_SCHEME} url names a dataset of format minari")
        return self

    @property
    def bundled_path(self) -> Path | None:
        return Path(__file__).resolve().parent / "bundled" / self.bundled if self.bundled else None

    @property
    def hub_id(self) -> str | None:
        """OWNER/NAME of a Hugging Face Hub dataset, for a url of the hf:// scheme."""
        if self.url is None or not self.url.startswith(HUB_SCHEME):
            return None
        return self.url.removeprefix(HUB_SCHEME).strip("/")

    @property
    def minari_id(self) -> str | None:
        """The Minari id (D4RL/kitchen/complete-v2), for a url of the minari:// scheme."""
        if self.url is None or not self.url.startswith(MINARI_SCHEME):
            return None
        return self.url.removeprefix(MINARI_SCHEME).strip("/")

    @property
    def filename(self) -> str:
        """The URL's last path segment, when it is a plain file name (it becomes a path in
        the store's download cache), else the dataset's name."""
        assert self.url is not None
        last = self.url.split("?", 1)[0].split("#", 1)[0].rstrip("/").rsplit("/", 1)[-1]
        if valid_name(last):
            return last
        return f"{self.name}.bin" if valid_name(self.name) else "data.bin"


def _registry_files() -> list[Path]:
    here = Path(__file__).resolve()
    packaged = here.parent.parent / "datasets.toml"  # in a wheel
    repo = here.parents[3] / "datasets.toml"  # in a source checkout
    files = [packaged if packaged.is_file() else repo]
    extra = os.environ.get("DIDI_DATASETS")
    if extra:
        files.append(Path(extra))
    return files


def load_registry() -> dict[str, DatasetEntry]:
    entries: dict[str, DatasetEntry] = {}
    for path in _registry_files():
        if not path.is_file():
            raise DataError(
                f"dataset registry not found: {path}", hint="reinstall didi or fix DIDI_DATASETS"
            )
        try:
            raw = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise DataError(
                f"{path} is not valid TOML ({exc})", hint="fix the registry file"
            ) from None
        for name, table in raw.items():
            try:
                entries[name] = DatasetEntry.model_validate({"name": name, **table})
            except ValidationError as exc:
                first = exc.errors()[0]
                raise DataError(
                    f"{path}: entry '{name}' is invalid ({first['msg']})",
                    hint="fix the registry file",
                ) from None
    return entries


def lookup(name: str) -> DatasetEntry:
    registry = load_registry()
    if name in registry:
        return registry[name]
    raise UsageError(
        f"unknown dataset '{name}'",
        hint="see `didi fetch-data --list`, or import a local copy with --from PATH",
    )
