"""``didi export``: skills written out as one module, for use without didi.

What goes out is ``SkillsModule`` (``Skills.as_module()``): ``Skills.act`` as one torch
module, normaliser and executor inside, raw units in and out, any batch size. Three forms:

- ``safetensors``: its state dict (``model.safetensors``); ``config.json`` carries the
  skills settings that rebuild it, so ``didi_cli.load_skills(DIR)`` (and
  ``hf://owner/name`` once pushed) loads it back as ``Skills``;
- ``torchscript``: the traced module (``model.pt``, for ``torch.jit.load``);
- ``onnx``: the module through torch's dynamo exporter (``model.onnx``, any ONNX runtime).

Every export is run back as its users will run it and compared with ``act`` at batch
sizes 1 and 5 before it leaves its staging directory. ``act`` does not clip; the action
bounds are in ``config.json`` for callers that do, as ``Skills.controller`` does.
safetensors, onnx, onnxscript and onnxruntime are imported inside the functions that use
them, so the CLI starts without them.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import tempfile
import uuid
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from didi_cli.errors import DidiError, UsageError
from didi_cli.skills.behaviour import Skills, SkillsModule
from didi_cli.skills.hub import (
    CARD_FILE,
    CONFIG_FILE,
    EXPORT_KIND,
    EXPORT_VERSION,
    FORMATS,
    WEIGHTS_FILE,
    Format,
    check_repo_id,
    hub_client,
    needs_package,
    push_to_hub,
    read_config,
)
from didi_cli.skills.load import load_export, load_skill_library, record_of
from didi_cli.store import Artifact, os_error_in, sha256_file, write_failure
from didi_cli.version import __version__

CHECK_BATCHES = (1, 5)
CHECK_TOLERANCE = 1e-5  # largest difference from act, in normalised action units


# ---- what config.json says ---------------------------------------------------------------
def input_names(history: int) -> list[str]:
    return ["observation", "skill"] + (["past"] if history > 1 else [])


def export_config(skills: Skills, module: SkillsModule, fmt: Format) -> dict[str, Any]:
    """What sits beside the weights: shapes, names, units, where it came from, and the
    skills settings (what rebuilds the module from a safetensors export)."""
    from didi_cli.envs import action_bounds, simulable

    artifact = skills.artifact
    bounds = action_bounds(skills.env_id) if skills.env_id and simulable(skills.env_id) else None
    k, h = module.num_skills, module.history
    mixture = "; a mixture reads none (it acts by its likeliest mode)" if module.mixture else ""
    inputs = [
        {
            "name": "observation",
            "shape": ["batch", module.obs_dim],
            "dtype": "float32",
            "units": "raw (as the environment gives them)",
        },
        {
            "name": "skill",
            "shape": ["batch", k],
            "dtype": "float32",
            "units": "skill vector: one-hot for skill k, convex combinations interpolate" + mixture,
        },
    ]
    if h > 1:
        inputs.append(
            {
                "name": "past",
                "shape": ["batch", h - 1, module.obs_dim],
                "dtype": "float32",
                "units": "raw: the observations before each one, oldest first "
                "(at an episode's start, the first observation repeated)",
            }
        )
    return {
        "kind": EXPORT_KIND,
        "export_version": EXPORT_VERSION,
        "format": fmt,
        "weights": WEIGHTS_FILE[fmt],
        "didi_version": __version__,
        "source": {
            "artifact": artifact.ref if artifact is not None else None,
            "sha256": artifact.as_parent("source").sha256 if artifact is not None else None,
        },
        "env_id": skills.env_id,
        "obs_dim": module.obs_dim,
        "act_dim": module.act_dim,
        "num_skills": k,
        "skill_dim": k,
        "policy": "mixture" if module.mixture else "skills",
        "horizon": module.horizon,
        "execute": skills.execute,
        "history": h,
        "inputs": inputs,
        "outputs": [
            {
                "name": "action",
                "shape": ["batch", module.act_dim],
                "dtype": "float32",
                "units": "raw (unclipped; clip to action_low/action_high where they are given)",
            }
        ],
        "action_low": None if bounds is None else [float(v) for v in bounds[0]],
        "action_high": None if bounds is None else [float(v) for v in bounds[1]],
        "skills_config": dict(artifact.manifest.config) if artifact is not None else None,
    }


def model_card(config: dict[str, Any], repo_id: str | None = None) -> str:
    """A short README.md: what the export is, what goes in and out, how to run it."""
    source = config["source"]["artifact"] or "skills built in Python"

    def shape(entry: dict[str, Any]) -> str:
        return f"`{entry['name']}` ({', '.join(map(str, entry['shape']))})"

    names = ", ".join(shape(i) for i in config["inputs"])
    feed = ", ".join(i["name"] for i in config["inputs"])
    usage = {
        "safetensors": [
            'import didi_cli  # pip install "didi-cli[hub]"',
            f'skills = didi_cli.load_skills("{f"hf://{repo_id}" if repo_id else "DIR"}")',
            "action = skills.act(obs, skill=0)  # or skills.as_module() for torch code",
        ],
        "torchscript": [
            "import torch",
            'module = torch.jit.load("model.pt")',
            f"action = module({feed})  # float32 tensors",
        ],
        "onnx": [
            "import onnxruntime",
            'session = onnxruntime.InferenceSession("model.onnx")',
            f'(action,) = session.run(["action"], {{...}})  # float32 arrays: {feed}',
        ],
    }[config["format"]]
    return "\n".join(
        [
            "---",
            "library_name: didi-cli",
            "tags: [didi, skills, offline-reinforcement-learning, robotics]",
            "---",
            f"# didi skills: {source}",
            "",
            f"{config['num_skills']} skill(s) for `{config['env_id'] or 'an offline dataset'}`, "
            f"exported by didi {config['didi_version']} as {config['format']}. One forward pass "
            "maps raw observations and a skill vector to raw actions, as `Skills.act` does "
            "(normaliser and executor inside); `config.json` gives the shapes, units and "
            "action bounds.",
            "",
            f"- inputs: {names}",
            f"- output: {shape(config['outputs'][0])}, raw units, unclipped",
            f"- a plan spans {config['horizon']} steps; closed loop executes "
            f"{config['execute']} of them before the next",
            "",
            "```python",
            *usage,
            "```",
            "",
        ]
    )


# ---- writing -----------------------------------------------------------------------------
@dataclass
class ExportResult:
    """What an export wrote: the directory, its files, its config.json, and how far the
    written export's actions lie from ``act`` (raw units, the largest over the check)."""

    out: Path | None  # None: written to a temporary directory, pushed, and removed
    files: list[str]
    config: dict[str, Any]
    max_abs_diff: float
    hub_url: str | None = None
    checked_batches: tuple[int, ...] = field(default=CHECK_BATCHES)


def check_format(fmt: str) -> Format:
    for known in FORMATS:
        if fmt == known:
            return known
    raise UsageError(f"unknown export format '{fmt}'", hint=f"use one of: {', '.join(FORMATS)}")


def check_out(out: Path) -> None:
    """Refuses an --out that cannot become the export's directory, before any work."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} is a file", hint="pass a directory (new or existing)")
    if not out.exists() and not out.parent.is_dir():
        raise UsageError(
            f"--out {out}: the directory {out.parent} does not exist",
            hint="create it, or export into an existing directory",
        )


def export_artifact(
    artifact: Artifact,
    fmt: str,
    out: Path | None,
    *,
    hub_repo: str | None = None,
    private: bool = False,
) -> ExportResult:
    """``didi export``: a skills artifact's distilled policy written to ``out`` and/or
    pushed to the Hub repository ``hub_repo`` (safetensors only: what loads back)."""
    fmt = check_format(fmt)
    if hub_repo is not None:
        check_repo_id(hub_repo)
        if fmt != "safetensors":
            raise UsageError(
                f"--hub-repo pushes the safetensors export, not {fmt}",
                hint="leave out --format (load_skills('hf://...') rebuilds from safetensors)",
            )
        hub_client()  # a missing client is said before any work
    if out is None and hub_repo is None:
        raise UsageError(
            "nowhere to export to", hint="pass --out DIR, --hub-repo OWNER/NAME or both"
        )
    if out is not None:
        check_out(out)
    skills = distilled(artifact)
    if out is not None:
        result = export_skills(skills, fmt, out, repo_id=hub_repo)
        if hub_repo is not None:
            result.hub_url = push_to_hub(out, hub_repo, private=private)
        return result
    assert hub_repo is not None
    with tempfile.TemporaryDirectory(prefix="didi-export-") as tmp:
        result = export_skills(skills, fmt, Path(tmp) / "export", repo_id=hub_repo)
        result.hub_url = push_to_hub(Path(tmp) / "export", hub_repo, private=private)
    result.out = None
    return result


def distilled(artifact: Artifact) -> Skills:
    """The ``Skills`` of a skills artifact; a diffuser artifact is refused (it samples its
    prior under guidance at every plan: no single forward pass to export)."""
    if record_of(artifact).method == "diffuser":
        raise UsageError(
            f"{artifact.ref} is a Diffuser planner: it samples its prior at every plan, "
            "with no single forward pass to export",
            hint="export distilled skills (any method but diffuser)",
        )
    return load_skill_library(artifact)


def export_skills(
    skills: Skills, fmt: str, out: Path, *, repo_id: str | None = None
) -> ExportResult:
    """Writes ``skills`` as ``fmt`` (safetensors, torchscript, onnx) with config.json and a
    model card into ``out`` (created if missing; files of the same names replaced), after
    checking that the written export gives ``act``'s actions at batch sizes 1 and 5."""
    fmt = check_format(fmt)
    check_out(out)
    needs_package(fmt)
    if fmt == "safetensors" and skills.artifact is None:
        raise UsageError(
            "a safetensors export is rebuilt from its skills artifact's settings, and these "
            "skills were built in Python",
            hint="export torchscript or onnx, or save skills.as_module().state_dict()",
        )
    module = skills.as_module().cpu().requires_grad_(False)  # actions out, no graph
    config = export_config(skills, module, fmt)
    staging = out.parent / f".{out.name}.export-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    try:
        with writing_to(out):
            staging.mkdir()
            weights = staging / WEIGHTS_FILE[fmt]
            _WRITERS[fmt](module, weights)
            config["files"] = {
                weights.name: {"sha256": sha256_file(weights), "bytes": weights.stat().st_size}
            }
            (staging / CONFIG_FILE).write_text(json.dumps(config, indent=2) + "\n")
            (staging / CARD_FILE).write_text(model_card(config, repo_id))
            diff = check_export(skills, staging)
            names = sorted(p.name for p in staging.iterdir())
            if not out.exists():
                os.rename(staging, out)
            else:
                for name in names:
                    os.replace(staging / name, out / name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return ExportResult(out, names, config, diff)


@contextmanager
def writing_to(out: Path) -> Iterator[None]:
    """A failed write as one line about ``out``: no space is the disk's (as for the store),
    anything else (read-only, no permission) a place the user should not have named."""
    try:
        yield
    except DidiError:
        raise
    except (OSError, RuntimeError) as exc:  # torch and onnx wrap the OSErrors of their writes
        os_error = os_error_in(exc)
        if os_error is None:
            raise
        failure = write_failure(os_error, out)
        if failure is not None and os_error.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
            raise failure from None
        raise UsageError(
            f"--out {out}: cannot write there ({os.strerror(os_error.errno or 0)})",
            hint="export to a directory you may write to",
        ) from None


def example_inputs(module: SkillsModule, batch: int, seed: int = 0) -> tuple[torch.Tensor, ...]:
    """Raw observations inside the data's range, skill vectors (one-hot for batch 1, convex
    combinations otherwise) and, with history, past observations: what a check feeds."""
    g = torch.Generator().manual_seed(seed + batch)
    low = module.policy.normalizer.low[: module.obs_dim].cpu()
    high = module.policy.normalizer.high[: module.obs_dim].cpu()

    def observations(*shape: int) -> torch.Tensor:
        return low + (high - low) * torch.rand(*shape, module.obs_dim, generator=g)

    k = module.num_skills
    if batch == 1:
        skill = nn.functional.one_hot(torch.tensor([k - 1]), k).float()
    else:
        skill = torch.softmax(3 * torch.randn(batch, k, generator=g), dim=-1)
    inputs: tuple[torch.Tensor, ...] = (observations(batch), skill)
    if module.history > 1:
        inputs += (observations(batch, module.history - 1),)
    return inputs


def _write_safetensors(module: SkillsModule, path: Path) -> None:
    from safetensors.torch import save_file

    state = {k: v.detach().cpu().contiguous() for k, v in module.state_dict().items()}
    save_file(state, str(path), metadata={"format": "pt", "didi_version": __version__})


def _write_torchscript(module: SkillsModule, path: Path) -> None:
    with warnings.catch_warnings():  # the tracer's notes on Python values read off shapes
        warnings.simplefilter("ignore")
        traced = torch.jit.trace(module, example_inputs(module, 2), check_trace=False)
    traced.save(str(path))


def _write_onnx(module: SkillsModule, path: Path) -> None:
    import contextlib
    import logging
    import sys

    batch = torch.export.Dim("batch")
    names = input_names(module.history)
    dynamic = {key: {0: batch} for key in ("obs", "skill", "past")[: len(names)]}
    quiet = logging.getLogger("torch.onnx")
    level = quiet.level
    quiet.setLevel(logging.ERROR)
    try:  # stdout is --json's, one object: whatever the exporter prints goes to stderr
        with contextlib.redirect_stdout(sys.stderr), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(
                module,
                example_inputs(module, 2),
                str(path),
                input_names=names,
                output_names=["action"],
                dynamic_shapes=dynamic,
                dynamo=True,
                external_data=False,
                verbose=False,
            )
    finally:
        quiet.setLevel(level)


_WRITERS = {
    "safetensors": _write_safetensors,
    "torchscript": _write_torchscript,
    "onnx": _write_onnx,
}


# ---- checking ----------------------------------------------------------------------------
def check_export(skills: Skills, folder: Path) -> float:
    """Runs the export in ``folder`` as its users will (safetensors: ``load_skills``;
    torchscript: ``torch.jit.load``; onnx: onnxruntime) at batch sizes 1 and 5 against
    ``skills.act``; the largest difference (raw units), or an error above tolerance."""
    config = read_config(folder)
    run = _runner(config, folder)
    module = skills.as_module().cpu()
    d = module.obs_dim + module.act_dim
    scale = module.policy.normalizer.units()[module.obs_dim : d].detach().cpu().numpy()
    worst, worst_normalised = 0.0, 0.0
    for batch in CHECK_BATCHES:
        inputs = example_inputs(module, batch)
        arrays = [x.numpy() for x in inputs]
        past = arrays[2] if len(arrays) > 2 else None
        want = skills.act(arrays[0], arrays[1], past)
        diff = np.abs(run(arrays) - want)
        worst = max(worst, float(diff.max()))
        worst_normalised = max(worst_normalised, float((diff / scale).max()))
    if worst_normalised > CHECK_TOLERANCE:
        raise DidiError(
            f"the {config['format']} export's actions differ from act by {worst:.3g} "
            "(raw units); nothing was written",
            hint="report it with the versions of torch and the exporter",
        )
    return worst


def _runner(config: dict[str, Any], folder: Path) -> Any:
    """A function of numpy inputs (observation, skill[, past]) -> numpy actions."""
    path = folder / config["weights"]
    if config["format"] == "safetensors":
        loaded = load_export(folder)
        return lambda a: loaded.act(a[0], a[1], a[2] if len(a) > 2 else None)
    if config["format"] == "torchscript":
        with warnings.catch_warnings():  # TorchScript is deprecated, not gone, in torch 2.x
            warnings.simplefilter("ignore", DeprecationWarning)
            traced = torch.jit.load(str(path), map_location="cpu")
        return lambda a: traced(*(torch.as_tensor(x) for x in a)).detach().numpy()
    import onnxruntime

    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    names = [i.name for i in session.get_inputs()]
    return lambda a: session.run(["action"], dict(zip(names, a, strict=True)))[0]
