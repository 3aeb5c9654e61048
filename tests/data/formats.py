"""Small LeRobot and Minari (Arrow) datasets written with pyarrow, in the layouts those
projects write, from the flat arrays of ``helpers.episode_arrays``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np


def _spans(arrays: dict[str, np.ndarray]) -> list[tuple[int, int]]:
    ends = np.flatnonzero(arrays["terminals"] | arrays["timeouts"]) + 1
    starts = np.concatenate([[0], ends[:-1]])
    return [(int(s), int(e)) for s, e in zip(starts, ends, strict=True)]


def _vectors(values: np.ndarray, fixed: bool) -> Any:
    import pyarrow as pa

    width = values.shape[1]
    flat = pa.array(values.reshape(-1), type=pa.float32())
    if fixed:  # what HF datasets writes for a Sequence with a length (LeRobot v3.0)
        return pa.FixedSizeListArray.from_arrays(flat, width)
    offsets = pa.array(np.arange(0, values.size + 1, width, dtype=np.int32))
    return pa.ListArray.from_arrays(offsets, flat)  # older writers: variable-length lists


def lerobot_features(obs_dim: int, act_dim: int, rewards: bool = True) -> dict[str, object]:
    motors = {"motors": [f"motor_{i}" for i in range(obs_dim)]}
    features: dict[str, object] = {
        "observation.image": {
            "dtype": "video",
            "shape": [96, 96, 3],
            "names": ["height", "width", "channel"],
        },
        "observation.state": {"dtype": "float32", "shape": [obs_dim], "names": motors},
        "action": {"dtype": "float32", "shape": [act_dim], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "next.reward": {"dtype": "float32", "shape": [1], "names": None},
        "next.done": {"dtype": "bool", "shape": [1], "names": None},
        "next.success": {"dtype": "bool", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }
    if not rewards:
        del features["next.reward"]
    return features


def write_lerobot(
    root: Path,
    arrays: dict[str, np.ndarray],
    version: str,
    *,
    rewards: bool = True,
    per_file: int = 2,
) -> Path:
    """A LeRobot dataset directory: v2.1 one Parquet file per episode with
    meta/episodes.jsonl; v3.0 ``per_file`` episodes per file, the files holding the
    episodes in reverse order and each file's rows shuffled (a reader must sort), with
    meta/episodes/chunk-000/file-000.parquet. Success marks the terminal episodes."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    spans = _spans(arrays)
    n = int(arrays["observations"].shape[0])
    obs_dim, act_dim = arrays["observations"].shape[1], arrays["actions"].shape[1]
    episode = np.zeros(n, np.int64)
    frame = np.zeros(n, np.int64)
    done = np.zeros(n, bool)
    for i, (s, e) in enumerate(spans):
        episode[s:e], frame[s:e], done[e - 1] = i, np.arange(e - s), True
    fixed = version.startswith("v3")

    def table(rows: np.ndarray) -> Any:
        columns = {
            "observation.state": _vectors(arrays["observations"][rows], fixed),
            "action": _vectors(arrays["actions"][rows], fixed),
            "episode_index": pa.array(episode[rows]),
            "frame_index": pa.array(frame[rows]),
            "timestamp": pa.array((frame[rows] / 10).astype(np.float32)),
            "next.reward": pa.array(arrays["rewards"][rows].astype(np.float32)),
            "next.done": pa.array(done[rows]),
            "next.success": pa.array(arrays["terminals"][rows]),
            "index": pa.array(rows.astype(np.int64)),
            "task_index": pa.array(np.zeros(len(rows), np.int64)),
        }
        if not rewards:
            del columns["next.reward"]
        return pa.table(columns)

    meta = root / "meta"
    meta.mkdir(parents=True)
    rng = np.random.default_rng(7)
    if not fixed:
        template = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
        for i, (s, e) in enumerate(spans):
            path = root / template.format(episode_chunk=0, episode_index=i)
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(table(np.arange(s, e)), path)
        lines = [
            json.dumps({"episode_index": i, "tasks": ["push"], "length": e - s})
            for i, (s, e) in enumerate(spans)
        ]
        (meta / "episodes.jsonl").write_text("\n".join(lines) + "\n")
        (meta / "tasks.jsonl").write_text(json.dumps({"task_index": 0, "task": "push"}) + "\n")
    else:
        template = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
        groups = [
            list(range(i, min(i + per_file, len(spans)))) for i in range(0, len(spans), per_file)
        ]
        rows_of = {}
        for file_index, group in enumerate(reversed(groups)):
            rows = np.concatenate([np.arange(*spans[i]) for i in group])
            rows = rng.permutation(rows)
            path = root / template.format(chunk_index=0, file_index=file_index)
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(table(rows), path)
            rows_of.update({i: file_index for i in group})
        listing = pa.table(
            {
                "episode_index": pa.array(np.arange(len(spans), dtype=np.int64)),
                "tasks": pa.array([["push"]] * len(spans)),
                "length": pa.array([e - s for s, e in spans], type=pa.int64()),
                "data/chunk_index": pa.array([0] * len(spans), type=pa.int64()),
                "data/file_index": pa.array([rows_of[i] for i in range(len(spans))]),
                "dataset_from_index": pa.array([s for s, _ in spans], type=pa.int64()),
                "dataset_to_index": pa.array([e for _, e in spans], type=pa.int64()),
            }
        )
        (meta / "episodes" / "chunk-000").mkdir(parents=True)
        pq.write_table(listing, meta / "episodes" / "chunk-000" / "file-000.parquet")
    info = {
        "codebase_version": version,
        "robot_type": "unknown",
        "total_episodes": len(spans),
        "total_frames": n,
        "total_tasks": 1,
        "chunks_size": 1000,
        "fps": 10,
        "splits": {"train": f"0:{len(spans)}"},
        "data_path": template,
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "features": lerobot_features(obs_dim, act_dim, rewards),
    }
    (meta / "info.json").write_text(json.dumps(info, indent=2))
    return root


def write_minari_arrow(
    root: Path,
    arrays: dict[str, np.ndarray],
    *,
    backend: str = "arrow",
    env_id: str | None = "didi/PushT-v0",
    refs: tuple[float, float] | None = (-1.0, 3.0),
) -> Path:
    """A Minari dataset directory with the arrow (or parquet) backend: episodes of T+1
    rows (actions, rewards, terminations, truncations padded by one) written by pyarrow's
    dataset writer partitioned on episode_id, as Minari 0.5 writes them."""
    import pyarrow as pa
    import pyarrow.dataset as ds

    data = root / "data"
    data.mkdir(parents=True)
    spans = _spans(arrays)
    for i, (s, e) in enumerate(spans):
        obs = arrays["observations"][s:e]
        obs = np.concatenate([obs, obs[-1:] + 1.0])  # the final observation
        act = np.concatenate([arrays["actions"][s:e], np.zeros_like(arrays["actions"][:1])])
        batch = pa.RecordBatch.from_pydict(
            {
                "episode_id": np.full(e - s + 1, i, dtype=np.int32),
                "observations": _vectors(obs, fixed=True),
                "actions": _vectors(act, fixed=True),
                "rewards": np.pad(arrays["rewards"][s:e].astype(np.float64), (0, 1)),
                "terminations": np.pad(arrays["terminals"][s:e], (0, 1)),
                "truncations": np.pad(arrays["timeouts"][s:e], (0, 1)),
            }
        )
        ds.write_dataset(
            batch,
            data,
            format=backend,
            partitioning=["episode_id"],
            existing_data_behavior="overwrite_or_ignore",
        )
        (data / str(i) / "metadata.json").write_text(json.dumps({"id": i, "total_steps": e - s}))
    meta: dict[str, object] = {
        "dataset_id": "test/toy/arrow-v0",
        "data_format": backend,
        "total_episodes": len(spans),
        "total_steps": int(arrays["observations"].shape[0]),
        "minari_version": "0.5.3",
    }
    if env_id is not None:
        spec = {"id": env_id, "entry_point": "x:Y", "max_episode_steps": 300, "kwargs": {}}
        meta["env_spec"] = json.dumps(spec)  # Minari stores the EnvSpec as JSON text
    if refs is not None:
        meta["ref_min_score"], meta["ref_max_score"] = refs
    (data / "metadata.json").write_text(json.dumps(meta))
    return root
