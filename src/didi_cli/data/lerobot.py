"""LeRobot datasets (format v2.0, v2.1 and v3.0), as the Hugging Face Hub holds them.

The layout: ``meta/info.json`` (codebase_version, features, the data_path template,
totals) and the frames as Parquet under ``data/``: in v2.x one file per episode
(``data/chunk-000/episode_000000.parquet``, listed in ``meta/episodes.jsonl``), in v3.0
several episodes per file (``data/chunk-000/file-000.parquet``, listed in
``meta/episodes/chunk-000/file-000.parquet``). Every frame carries its episode_index and
frame_index, so the episodes are rebuilt from the frames; the episode list only checks
that no data file is missing.

Mapping: ``observation.state`` -> observations, ``action`` -> actions, ``next.reward`` ->
rewards (without it the data is reward-less), ``next.success`` on an episode's last frame
-> terminal (else the episode ends as a timeout). Images and videos are left out.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from didi_cli.data.arrow import column_rows, require_pyarrow
from didi_cli.data.episodes import Episodes, validate
from didi_cli.data.imported import Imported, flat_rows
from didi_cli.errors import DataError, first_line

SUPPORTED = ("v2.0", "v2.1", "v3.0")
OBS, ACTION, REWARD = "observation.state", "action", "next.reward"
SUCCESS, DONE = "next.success", "next.done"
EPISODE, FRAME = "episode_index", "frame_index"
# columns every LeRobot frame has that are bookkeeping, not data
_BOOKKEEPING = {EPISODE, FRAME, "index", "timestamp", "task_index"}
_MAPPED = {OBS, ACTION, REWARD, SUCCESS, DONE} | _BOOKKEEPING
# Hub datasets recorded in a simulator didi has (used when the observations fit it)
HUB_ENVS = {"lerobot/pusht": "didi/PushT-legacy-v0"}  # the physics that recorded them
HUB_PATTERNS = ["meta/*", "data/*"]  # frames and metadata; never the videos


def is_lerobot(path: Path) -> bool:
    return path.is_dir() and (path / "meta" / "info.json").is_file()


def import_lerobot(path: Path) -> Imported:
    """A LeRobot dataset directory (the one holding meta/ and data/) as Episodes."""
    if not is_lerobot(path):
        raise DataError(
            f"{path} holds no meta/info.json",
            hint="pass the LeRobot dataset directory (the one holding meta/ and data/)",
        )
    info = _read_info(path)
    version = str(info["codebase_version"])
    features: dict[str, Any] = info["features"]
    for needed in (OBS, ACTION):
        if needed not in features:
            others = [k for k, f in features.items() if _is_numeric(f) and k not in _MAPPED]
            raise DataError(
                f"{path}: meta/info.json has no '{needed}' feature",
                hint=f"didi reads {OBS} and {ACTION}; the dataset's other numeric features "
                f"are: {', '.join(others) or 'none'}",
            )
    pa = require_pyarrow("LeRobot datasets", "lerobot")
    import pyarrow.parquet as pq

    wanted = [k for k in (OBS, ACTION, REWARD, SUCCESS, DONE, FRAME) if k in features]
    wanted.append(EPISODE)
    parts: dict[str, list[np.ndarray]] = {k: [] for k in wanted}
    for file in _data_files(path, info):
        where = str(file)
        try:
            table = pq.ParquetFile(file)
            names = table.schema_arrow.names
            missing = [k for k in wanted if k not in names]
            if missing:
                raise DataError(
                    f"{where} lacks the column(s) {', '.join(missing)}",
                    hint="meta/info.json declares them: the file is from another dataset "
                    "or damaged; download it again",
                )
            columns = table.read(columns=wanted)
        except (pa.ArrowException, OSError, ValueError) as exc:
            raise DataError(
                f"{where} is not a readable Parquet file ({first_line(exc)})",
                hint="the file is truncated or corrupt: download it again",
            ) from None
        for key in wanted:
            rows = column_rows(columns.column(key), key, where)
            if parts[key] and rows.shape[1:] != parts[key][0].shape[1:]:
                raise DataError(
                    f"{where}: '{key}' has {rows.shape[1:]} values per frame where the files "
                    f"before it have {parts[key][0].shape[1:]}",
                    hint="the file is from another dataset: download it again",
                )
            parts[key].append(rows)
    arrays = {k: np.concatenate(v) for k, v in parts.items()}
    episode = _single(arrays[EPISODE], EPISODE, path).astype(np.int64)
    n = episode.shape[0]
    if n == 0:
        raise DataError(f"{path} holds no frames", hint="check that data/ was downloaded")
    frame = _single(arrays[FRAME], FRAME, path).astype(np.int64) if FRAME in arrays else None
    # frames in order within episodes, episodes by index (files may list them in any order)
    order = np.lexsort((episode,) if frame is None else (frame, episode))  # stable
    arrays = {k: v[order] for k, v in arrays.items()}
    episode = episode[order]
    notes: dict[str, Any] = {"lerobot_version": version}
    starts = np.flatnonzero(np.diff(episode, prepend=episode[0] - 1))
    ends = np.append(starts[1:], n) - 1  # the last frame of each episode
    if frame is not None:
        _check_frames(frame[order], episode, starts, path, notes)
    _check_complete(path, info, version, episode[starts], np.diff(np.append(starts, n)))
    obs = flat_rows(arrays[OBS], "observations", notes)
    act = flat_rows(arrays[ACTION], "actions", notes)
    terminals = np.zeros(n, dtype=bool)
    if SUCCESS in arrays:
        terminals[ends] = _single(arrays[SUCCESS], SUCCESS, path).astype(bool)[ends]
    else:
        notes["terminals"] = f"no {SUCCESS} feature; every episode ends as a timeout"
    timeouts = np.zeros(n, dtype=bool)
    timeouts[ends] = ~terminals[ends]
    if DONE in arrays:
        done = _single(arrays[DONE], DONE, path).astype(bool)
        inside = int(done.sum() - done[ends].sum())
        if inside:
            notes["next_done"] = (
                f"{inside} frames marked {DONE} are not the last of their episode; "
                f"episodes end where {EPISODE} changes"
            )
    has_rewards = REWARD in arrays
    rewards = (
        _single(arrays[REWARD], REWARD, path).astype(np.float32)
        if has_rewards
        else np.zeros(n, dtype=np.float32)
    )
    left_out = _left_out(features)
    if left_out:
        notes["features_left_out"] = left_out
    episodes = Episodes(
        observations=obs, actions=act, rewards=rewards, terminals=terminals, timeouts=timeouts
    )
    validate(episodes, source=str(path))
    return Imported(episodes=episodes, has_rewards=has_rewards, notes=notes, format="lerobot")


def _read_info(path: Path) -> dict[str, Any]:
    file = path / "meta" / "info.json"
    try:
        info = json.loads(file.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(
            f"{file} is not readable JSON ({first_line(exc)})", hint="download the dataset again"
        ) from None
    if not isinstance(info, dict) or not isinstance(info.get("features"), dict):
        raise DataError(f"{file} has no 'features' table", hint="download the dataset again")
    version = info.get("codebase_version")
    if version not in SUPPORTED:
        hint = f"didi reads LeRobot format {', '.join(SUPPORTED)}"
        if isinstance(version, str) and version.startswith("v1"):
            hint = "convert it to v2.1 or v3.0 with LeRobot's conversion scripts, or fetch it again"
        raise DataError(f"{file}: codebase_version {version!r} is not supported", hint=hint)
    return info


def _data_files(path: Path, info: dict[str, Any]) -> list[Path]:
    """The Parquet files the data_path template describes ({...} fields as wildcards)."""
    template = info.get("data_path")
    if not isinstance(template, str) or "{" not in template:
        template = "data/*/*.parquet"
    if Path(template).is_absolute() or ".." in Path(template).parts:
        raise DataError(
            f"{path}: meta/info.json's data_path '{template}' points outside the dataset",
            hint="the dataset is damaged or hostile: get it from its source",
        )
    pattern = re.sub(r"\{[^}]*\}", "*", template)
    files = sorted(p for p in path.glob(pattern) if p.is_file())
    if not files:
        raise DataError(
            f"{path} holds no data files ({pattern})",
            hint="download the dataset's data/ folder too",
        )
    return files


def _single(array: np.ndarray, name: str, path: Path) -> np.ndarray:
    if array.ndim != 2 or array.shape[1] != 1:
        raise DataError(
            f"{path}: '{name}' has {array.shape[1]} values per frame, not one",
            hint="the dataset does not follow LeRobot's layout",
        )
    return array[:, 0]


def _check_frames(
    frame: np.ndarray, episode: np.ndarray, starts: np.ndarray, path: Path, notes: dict[str, Any]
) -> None:
    same = episode[1:] == episode[:-1]
    twice = np.flatnonzero(same & (frame[1:] == frame[:-1]))
    if twice.size:
        i = int(twice[0])
        raise DataError(
            f"{path}: episode {int(episode[i])} holds frame {int(frame[i])} twice",
            hint="a data file is there twice (or from another dataset): download it again",
        )
    gaps = int(np.sum(same & (frame[1:] - frame[:-1] != 1))) + int(np.sum(frame[starts] != 0))
    if gaps:
        notes["frame_gaps"] = f"{gaps} places where {FRAME} skips frames; imported as they are"


def _check_complete(
    path: Path, info: dict[str, Any], version: str, ids: np.ndarray, lengths: np.ndarray
) -> None:
    """The frames read against the episode list (else info.json's total): a missing data
    file (an interrupted download) is refused, not imported as a smaller dataset."""
    listed = _listed_lengths(path, version)
    got = dict(zip(ids.tolist(), lengths.tolist(), strict=True))
    hint = "a data file is missing or cut (an interrupted download?): download the dataset again"
    if listed is None:
        total = info.get("total_frames")
        if isinstance(total, int) and total != int(lengths.sum()):
            raise DataError(
                f"{path} holds {int(lengths.sum())} frames; meta/info.json declares {total}",
                hint=hint,
            )
        return
    absent = sorted(set(listed) - set(got))
    if absent:
        raise DataError(
            f"{path}: {len(absent)} of {len(listed)} listed episodes have no frames in data/ "
            f"(first: episode {absent[0]})",
            hint=hint,
        )
    for index, length in got.items():
        if index not in listed:
            raise DataError(
                f"{path}: data/ holds episode {index}, which the episode list does not name",
                hint="the data files are from another dataset: download the dataset again",
            )
        if listed[index] != length:
            raise DataError(
                f"{path}: episode {index} has {length} frames; the episode list says "
                f"{listed[index]}",
                hint=hint,
            )


def _listed_lengths(path: Path, version: str) -> dict[int, int] | None:
    """episode_index -> length from meta/episodes.jsonl (v2) or meta/episodes/ (v3), or
    None where the dataset has no episode list."""
    meta = path / "meta"
    if version.startswith("v2"):
        file = meta / "episodes.jsonl"
        if not file.is_file():
            return None
        out = {}
        for number, line in enumerate(file.read_text(encoding="utf-8").splitlines(), 1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
                out[int(row["episode_index"])] = int(row["length"])
            except (json.JSONDecodeError, KeyError, TypeError, ValueError):
                raise DataError(
                    f"{file}: line {number} is not an episode entry",
                    hint="download the dataset again",
                ) from None
        return out
    files = sorted((meta / "episodes").glob("**/*.parquet"))
    if not files:
        return None
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = {}
    for file in files:
        try:
            names = pq.ParquetFile(file).schema_arrow.names
            span = ["dataset_from_index", "dataset_to_index"]
            columns = [EPISODE, "length"] if "length" in names else [EPISODE, *span]
            if not set(columns) <= set(names):
                return None  # a list without lengths checks nothing
            table = pq.read_table(file, columns=columns)
        except (pa.ArrowException, OSError, ValueError) as exc:
            raise DataError(
                f"{file} is not a readable episode list ({first_line(exc)})",
                hint="download the dataset again",
            ) from None
        index, *rest = (table.column(c).to_numpy(zero_copy_only=False) for c in columns)
        length = rest[0] if len(rest) == 1 else rest[1] - rest[0]
        out.update(zip(index.astype(int).tolist(), length.astype(int).tolist(), strict=True))
    return out


def _is_numeric(feature: Any) -> bool:
    return isinstance(feature, dict) and feature.get("dtype") not in ("video", "image", "string")


def _left_out(features: dict[str, Any]) -> str:
    """The features the import does not carry over, with why, for the notes."""
    out = []
    for key, feature in features.items():
        if key in _MAPPED:
            continue
        dtype = feature.get("dtype") if isinstance(feature, dict) else None
        out.append(f"{key} ({dtype})" if dtype in ("video", "image", "string") else key)
    if not out:
        return ""
    return ", ".join(out) + f"; didi trains on {OBS} and {ACTION}"
