"""Minari datasets, in either of Minari's storage backends.

A dataset directory (``<minari root>/<namespace>/<name>-vN``) holds ``data/metadata.json``
(data_format, env_spec, ref_min_score, ref_max_score, ...) and the episodes:
- hdf5: ``data/main_data.hdf5`` with one ``episode_<i>`` group per episode;
- arrow / parquet: one directory per episode, ``data/<i>/`` (``episode_id=<i>`` as hive
  partitioning names it is read too), written by pyarrow's dataset writer. Its rows are
  T+1 per episode: actions, rewards, terminations and truncations are padded by one row
  to the length of the observations.

Episodes keep the source's order of episode ids; observations drop the final one (didi
stores one observation per action).

Dictionary observations are read in Gymnasium Robotics' goal layout (``observation``,
``achieved_goal``, ``desired_goal``, as Minari's D4RL/kitchen datasets hold them: an HDF5
group or an Arrow struct, each goal a dict again): didi keeps ``observation`` and drops
the goals, and says so. ``achieved_goal`` is a part of the state; ``desired_goal`` is
dropped only where it is one goal throughout the dataset (Kitchen's fixed tasks), since a
policy that does not see a goal that changes could not reach it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from didi_cli.data.arrow import column_rows, require_pyarrow
from didi_cli.data.episodes import from_episode_list, open_h5, read_h5_array
from didi_cli.data.imported import Imported, flat_rows
from didi_cli.data.sniff import require_hdf5
from didi_cli.errors import DataError, first_line

_ARROW_FORMATS = {"arrow": "ipc", "parquet": "parquet"}  # metadata's name -> pyarrow's
_STEP_KEYS = ("observations", "actions", "rewards", "terminations", "truncations")
_GOAL_KEYS = ("achieved_goal", "desired_goal")  # beside "observation" in a goal env


def minari_root() -> Path:
    """Where Minari keeps downloaded datasets (``minari download`` writes there)."""
    return Path(os.environ.get("MINARI_DATASETS_PATH") or Path.home() / ".minari" / "datasets")


def data_dir(path: Path) -> Path | None:
    """The directory holding a Minari dataset's metadata.json or main_data.hdf5."""
    for candidate in (path / "data", path):
        if (candidate / "main_data.hdf5").is_file() or (candidate / "metadata.json").is_file():
            return candidate
    return None


def is_minari(path: Path) -> bool:
    data = data_dir(path) if path.is_dir() else None
    return data is not None and _backend(data) is not None


def import_minari(path: Path) -> Imported:
    """A Minari dataset directory (or its main_data.hdf5) as Episodes."""
    if path.is_file():
        require_hdf5(path)
        meta = _read_metadata(path.parent)
        imported = _import_hdf5(path)
    else:
        data = data_dir(path)
        backend = _backend(data) if data is not None else None
        if data is None or backend is None:
            raise DataError(
                f"{path} holds no Minari data (data/metadata.json with data/main_data.hdf5 "
                "or episode directories)",
                hint="pass the dataset's directory (the one holding data/)",
            )
        meta = _read_metadata(data)
        if backend == "hdf5":
            imported = _import_hdf5(data / "main_data.hdf5")
        else:
            imported = _import_arrow(data, backend)
    _apply_metadata(imported, meta)
    return imported


def _backend(data: Path) -> str | None:
    """hdf5, arrow or parquet: from metadata.json's data_format, else from the files."""
    meta = data / "metadata.json"
    if meta.is_file():
        try:
            declared = json.loads(meta.read_text(encoding="utf-8")).get("data_format")
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError):
            declared = None
        if declared in ("hdf5", *_ARROW_FORMATS):
            return str(declared)
    if (data / "main_data.hdf5").is_file():
        return "hdf5"
    for child in _episode_dirs(data).values():
        for file in child.iterdir():
            if file.suffix in (".arrow", ".parquet"):
                return file.suffix.removeprefix(".")
    return None


def _read_metadata(data: Path) -> dict[str, Any]:
    file = data / "metadata.json"
    if not file.is_file():
        return {}
    try:
        meta = json.loads(file.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(
            f"{file} is not readable JSON ({first_line(exc)})",
            hint="the Minari dataset is damaged: download it again",
        ) from None
    return meta if isinstance(meta, dict) else {}


def _apply_metadata(imported: Imported, meta: dict[str, Any]) -> None:
    """The env the data was recorded in and the reference scores, from metadata.json."""
    spec = meta.get("env_spec")
    if isinstance(spec, str):  # Minari stores the EnvSpec as JSON text inside the JSON
        try:
            spec = json.loads(spec)
        except json.JSONDecodeError:
            spec = None
    if isinstance(spec, dict) and isinstance(spec.get("id"), str):
        imported.env = spec["id"]
        imported.notes["minari_env_id"] = spec["id"]
    if isinstance(meta.get("dataset_id"), str):
        imported.notes["minari_dataset_id"] = meta["dataset_id"]
    for key in ("ref_min_score", "ref_max_score"):
        value = meta.get(key)
        if isinstance(value, int | float) and not isinstance(value, bool):
            imported.notes[key] = float(value)


def _episode_dirs(data: Path) -> dict[int, Path]:
    """Episode id -> its directory: ``<i>`` (Minari's writer) or ``episode_id=<i>``."""
    out = {}
    for child in data.iterdir():
        name = child.name.removeprefix("episode_id=")
        if child.is_dir() and name.isdigit():
            out[int(name)] = child
    return out


def _import_arrow(data: Path, backend: str) -> Imported:
    pa = require_pyarrow("Minari Arrow datasets", "minari")
    import pyarrow.dataset as ds

    episodes = _episode_dirs(data)
    if not episodes:
        raise DataError(f"{data} holds no episode directories", hint="is this a Minari dataset?")
    notes: dict[str, Any] = {"minari_backend": backend}
    observations, actions, rewards, terminated = [], [], [], []
    goals: list[np.ndarray] = []
    for index in sorted(episodes):
        where = f"{data}: episode {index}"
        try:
            table = ds.dataset(
                str(episodes[index]),
                format=_ARROW_FORMATS[backend],
                ignore_prefixes=[".", "_", "metadata.json"],
            ).to_table()
        except (pa.ArrowException, OSError, ValueError) as exc:
            raise DataError(
                f"{where} could not be read ({first_line(exc)})",
                hint="the Minari dataset is damaged: download it again",
            ) from None
        missing = [k for k in _STEP_KEYS if k not in table.column_names]
        if missing:
            raise DataError(
                f"{where} lacks {', '.join(missing)}", hint="the Minari dataset is incomplete"
            )
        rows = table.num_rows
        if rows < 2:
            raise DataError(f"{where} is empty", hint="remove empty episodes from the source")
        steps = rows - 1  # the last row holds the final observation; the rest is padding
        # observations, which may be a struct, are read below
        col = {k: column_rows(table.column(k), k, where) for k in _STEP_KEYS[1:]}
        if pa.types.is_struct(table.schema.field("observations").type):
            parts = _arrow_parts(table.column("observations"), where)
            obs, goal = _goal_env_observation(parts, where)
            goals.append(goal)
        else:
            obs = column_rows(table.column("observations"), "observations", where)
        observations.append(flat_rows(obs[:steps], "observations", notes))
        actions.append(flat_rows(col["actions"][:steps], "actions", notes))
        rewards.append(col["rewards"][:steps].astype(np.float32).reshape(-1))
        terminated.append(bool(col["terminations"][steps - 1].any()))
    _drop_goals(goals, str(data), notes)
    episodes_ = from_episode_list(observations, actions, rewards, terminated, source=str(data))
    return Imported(episodes=episodes_, has_rewards=True, notes=notes, format="minari")


def _import_hdf5(file: Path) -> Imported:
    observations, actions, rewards, terminated = [], [], [], []
    notes: dict[str, Any] = {"minari_file": str(file)}
    goals: list[np.ndarray] = []
    with open_h5(file) as f:
        numbered = {}
        for k in f:
            if k.startswith("episode_"):
                index = k.removeprefix("episode_")
                if not index.isdigit():
                    raise DataError(
                        f"{file}: '{k}' is not an episode_<number> group",
                        hint="the Minari file is damaged: download it again",
                    )
                numbered[int(index)] = k
        keys = [numbered[i] for i in sorted(numbered)]
        if not keys:
            raise DataError(f"{file} holds no episode_<i> groups", hint="is this a Minari dataset?")
        for key in keys:
            group = f[key]
            if not hasattr(group, "keys"):
                raise DataError(f"{file}: {key} is not a group", hint="the Minari file is damaged")
            for needed in _STEP_KEYS:
                if needed not in group:
                    raise DataError(
                        f"{file}: {key} lacks '{needed}'", hint="the Minari file is incomplete"
                    )
            where = f"{file}: {key}"
            if hasattr(group["observations"], "shape"):
                obs = read_h5_array(group, "observations", source=where)
            else:  # a group: dictionary observations
                obs, goal = _goal_env_observation(_h5_parts(group["observations"], where), where)
                goals.append(goal)
            act = read_h5_array(group, "actions", source=where)
            obs, act = flat_rows(obs, "observations", notes), flat_rows(act, "actions", notes)
            steps = act.shape[0]
            if steps == 0:
                raise DataError(
                    f"{file}: {key} is empty", hint="remove empty episodes from the source"
                )
            if obs.shape[0] == steps + 1:
                obs = obs[:-1]  # Minari stores the final observation too
            elif obs.shape[0] != steps:
                raise DataError(
                    f"{file}: {key} has {obs.shape[0]} observations for {steps} actions",
                    hint="Minari episodes hold T+1 observations for T actions",
                )
            rew = read_h5_array(group, "rewards", source=where).astype(np.float32).reshape(-1)
            done = read_h5_array(group, "terminations", source=where).astype(bool).reshape(-1)
            if rew.shape[0] != steps or done.shape[0] != steps:
                raise DataError(
                    f"{file}: {key} has mismatched lengths (actions {steps}, "
                    f"rewards {rew.shape[0]}, terminations {done.shape[0]})",
                    hint="every per-step array needs one row per action",
                )
            observations.append(obs)
            actions.append(act)
            rewards.append(rew)
            terminated.append(bool(done[-1]))
    _drop_goals(goals, str(file), notes)
    episodes = from_episode_list(observations, actions, rewards, terminated, source=str(file))
    return Imported(episodes=episodes, has_rewards=True, notes=notes, format="minari")


# ---- dictionary observations ------------------------------------------------------------
def _h5_parts(group: Any, where: str) -> dict[str, np.ndarray]:
    """Every dataset under an HDF5 group, by its path in it ("desired_goal/kettle")."""
    names: list[str] = []
    group.visititems(lambda name, item: names.append(name) if hasattr(item, "shape") else None)
    return {name: read_h5_array(group, name, source=where) for name in names}


def _arrow_parts(column: Any, where: str) -> dict[str, np.ndarray]:
    """Every leaf of an Arrow struct column as (N, D) rows, by its path ("desired_goal/kettle")."""
    import pyarrow as pa

    parts: dict[str, np.ndarray] = {}

    def walk(array: Any, path: str) -> None:
        if not pa.types.is_struct(array.type):
            parts[path] = column_rows(array, f"observations/{path}", where)
            return
        for i in range(array.type.num_fields):
            name = array.type.field(i).name
            walk(array.field(i), f"{path}/{name}" if path else name)

    walk(column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column, "")
    return parts


def _goal_env_observation(
    parts: dict[str, np.ndarray], where: str
) -> tuple[np.ndarray, np.ndarray]:
    """(observation rows, the distinct desired-goal rows) of one episode's dictionary
    observations, given as their parts by path."""
    top = sorted({path.split("/", 1)[0] for path in parts})
    if "observation" not in parts or set(top) - {"observation", *_GOAL_KEYS}:
        raise DataError(
            f"{where} has dictionary observations ({', '.join(top)})",
            hint="didi reads flat observations, or a goal env's observation, achieved_goal "
            "and desired_goal: flatten them first",
        )
    observation = parts["observation"]
    goal_paths = sorted(p for p in parts if p.split("/", 1)[0] == "desired_goal")
    goal = np.concatenate(
        [np.asarray(parts[p]).reshape(len(observation), -1) for p in goal_paths]
        or [np.zeros((len(observation), 0))],
        axis=1,
    )
    return observation, np.unique(goal, axis=0)


def _drop_goals(goals: list[np.ndarray], source: str, notes: dict[str, Any]) -> None:
    """Notes the goals left out, after checking that the desired goal is one throughout."""
    if not goals:
        return
    distinct = np.unique(np.concatenate(goals), axis=0)
    if len(distinct) > 1:
        raise DataError(
            f"{source}: desired_goal takes {len(distinct)} values; didi keeps only "
            "'observation', which would lose the goal",
            hint="flatten each step's observation and desired_goal into one array first",
        )
    notes["goal_observations"] = (
        "kept 'observation'; dropped achieved_goal (a part of the state) and desired_goal "
        "(one goal throughout the dataset)"
    )
