"""Configuration: TOML files and ``--set key=value`` overrides, validated by pydantic.

Every component declares a frozen pydantic model with ``extra="forbid"``; this module
merges defaults < registry/preset values < ``--config FILE`` < ``--set`` (later wins) and
turns validation failures into one-line usage errors that list the valid keys.
"""

from __future__ import annotations

import json
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, ValidationError

from didi_cli.errors import UsageError

M = TypeVar("M", bound=BaseModel)

# the training forward passes' precision (``train.loop.autocast``)
Precision = Literal["auto", "fp32", "bf16"]
PRECISION_HELP = "forward passes in training: auto (bf16 on GPUs with it), fp32 or bf16"
COMPILE_HELP = "training networks through torch.compile (results/scale.md: when it pays)"


class Config(BaseModel):
    """Base of every component's config: unknown keys are errors, values are immutable.

    Numbers given for text fields are taken as text, so ``--set shape=7`` means "7".
    Floats are finite: ``inf`` or ``nan`` is refused.
    """

    model_config = ConfigDict(
        extra="forbid", frozen=True, coerce_numbers_to_str=True, allow_inf_nan=False
    )


def parse_set(items: Sequence[str]) -> dict[str, Any]:
    """Turns ``["a.b=1", "c=x"]`` into ``{"a": {"b": 1}, "c": "x"}``; values are TOML literals."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UsageError(
                f"--set expects key=value, got '{item}'", hint="write it as --set key=value"
            )
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()  # a bare word is a string
        node = out
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise UsageError(f"--set {key}: '{part}' is not a table", hint="check the key path")
        node[leaf] = value
    return out


SHIPPED = Path(__file__).parent / "configs"  # named configs: --config locomotion


def shipped_configs() -> list[str]:
    return sorted(p.stem for p in SHIPPED.glob("*.toml"))


def load_toml(path: Path) -> dict[str, Any]:
    """A TOML config file, or a shipped config by name (``--config locomotion``)."""
    named = SHIPPED / f"{path}.toml"
    if not path.is_file() and str(path) == path.name and not path.suffix and named.is_file():
        path = named
    if not path.is_file():
        raise UsageError(
            f"config file not found: {path}",
            hint="check the --config path, or name a shipped config: "
            + ", ".join(shipped_configs()),
        )
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise UsageError(
            f"config file {path} is not UTF-8 text", hint="save it as UTF-8 TOML"
        ) from None
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(
            f"config file {path} is not valid TOML ({exc})", hint="fix the file"
        ) from None
    except OSError as exc:
        raise UsageError(
            f"config file {path} cannot be read ({exc.strerror})",
            hint="check the file and its permissions",
        ) from None


def merge(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """Deep merge; override wins."""
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def resolve(
    model: type[M],
    *,
    preset: Mapping[str, Any] | None = None,
    config_file: Path | None = None,
    sets: Sequence[str] = (),
    overrides: Mapping[str, Any] | None = None,
) -> M:
    """Builds ``model`` from defaults < preset < config file < --set < explicit overrides."""
    values: dict[str, Any] = dict(preset or {})
    if config_file is not None:
        values = merge(values, load_toml(config_file))
    values = merge(values, parse_set(sets))
    values = merge(values, {k: v for k, v in (overrides or {}).items() if v is not None})
    try:
        return model.model_validate(values)
    except ValidationError as exc:
        raise usage_error_from(exc, model) from None


def usage_error_from(exc: ValidationError, model: type[BaseModel]) -> UsageError:
    err = exc.errors()[0]
    key = ".".join(str(p) for p in err["loc"])
    valid = ", ".join(model.model_fields)
    if err["type"] == "extra_forbidden":
        return UsageError(f"unknown config key '{key}'", hint=f"valid keys are: {valid}")
    message = str(err["msg"]).removeprefix("Value error, ")
    if not key:  # a rule across several keys
        return UsageError(f"config: {message}", hint="change one of the keys it names")
    return UsageError(f"config key '{key}': {message}", hint=f"valid keys are: {valid}")


def as_toml(model: type[BaseModel]) -> str:
    """Every key of ``model`` with its default, a comment of help above it, in the TOML that
    ``--config`` reads (a nested config becomes a table; a key without a default value is
    shown commented out)."""
    lines: list[str] = []
    tables: list[str] = []
    for key, field in model.model_fields.items():
        annotation = field.annotation
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            tables += ["", f"[{key}]", *as_toml(annotation).splitlines()]
            continue
        lines.append(f"# {field.description or key}")
        default = field.get_default(call_default_factory=True)
        lines.append(f"# {key} = (unset)" if default is None else f"{key} = {toml_value(default)}")
    return "\n".join([*lines, *tables]) + "\n"


def toml_value(value: Any) -> str:
    """A value as an inline TOML literal."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string takes JSON's escapes
    if isinstance(value, BaseModel):
        return toml_value(value.model_dump(mode="json"))
    if isinstance(value, dict):
        return (
            "{ " + ", ".join(f"{json.dumps(k)} = {toml_value(v)}" for k, v in value.items()) + " }"
        )
    if isinstance(value, tuple | list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML literal for {type(value).__name__}")
