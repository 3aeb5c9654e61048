"""Test helpers: small datasets in every supported format, made on the spot."""

from __future__ import annotations

import json
import socket
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import h5py
import numpy as np

SHARED_PUSHT = (
    Path(__file__).resolve().parents[2] / "shared" / "datasets" / "pusht_cchi_v7_replay.zarr"
)


def episode_arrays(
    lengths: list[int], obs_dim: int = 3, act_dim: int = 2, seed: int = 0
) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    n = sum(lengths)
    ends = np.cumsum(lengths) - 1
    terminals = np.zeros(n, bool)
    timeouts = np.zeros(n, bool)
    terminals[ends[0]] = True
    timeouts[ends[1:]] = True
    return {
        "observations": rng.normal(size=(n, obs_dim)).astype(np.float32),
        "actions": rng.uniform(-1, 1, size=(n, act_dim)).astype(np.float32),
        "rewards": rng.normal(size=n).astype(np.float32),
        "terminals": terminals,
        "timeouts": timeouts,
    }


def write_d4rl(path: Path, arrays: dict[str, np.ndarray]) -> Path:
    with h5py.File(path, "w") as f:
        for key, value in arrays.items():
            f.create_dataset(key, data=value)
        f.create_dataset(
            "next_observations", data=arrays["observations"]
        )  # D4RL extras are ignored
    return path


def write_minari(root: Path, arrays: dict[str, np.ndarray]) -> Path:
    """A Minari dataset directory made from flat arrays (T+1 observations per episode)."""
    data = root / "data"
    data.mkdir(parents=True)
    ends = np.flatnonzero(arrays["terminals"] | arrays["timeouts"]) + 1
    starts = np.concatenate([[0], ends[:-1]])
    with h5py.File(data / "main_data.hdf5", "w") as f:
        for i, (s, e) in enumerate(zip(starts, ends, strict=True)):
            g = f.create_group(f"episode_{i}")
            obs = arrays["observations"][s:e]
            g.create_dataset("observations", data=np.concatenate([obs, obs[-1:] + 1.0]))
            g.create_dataset("actions", data=arrays["actions"][s:e])
            g.create_dataset("rewards", data=arrays["rewards"][s:e])
            g.create_dataset("terminations", data=arrays["terminals"][s:e])
            g.create_dataset("truncations", data=arrays["timeouts"][s:e])
    (data / "metadata.json").write_text(json.dumps({"dataset_id": "test/toy/expert-v0"}))
    return root


def write_zarr(path: Path, state: np.ndarray, action: np.ndarray, episode_ends: np.ndarray) -> Path:
    import zarr

    group = zarr.open_group(str(path), mode="w", zarr_format=2)
    # every chunk written, as Diffusion Policy's zarr-2 stores have them (zarr 3 leaves out
    # chunks equal to the fill value unless told otherwise)
    every = {"write_empty_chunks": True}
    group.create_array("data/state", data=state, config=every)
    group.create_array("data/action", data=action, config=every)
    group.create_array("meta/episode_ends", data=episode_ends, config=every)
    return path


def store_files(root: Path) -> dict[str, bytes]:
    """Every file under the store with its bytes: 'store unchanged' means this is equal."""
    if not root.exists():
        return {}
    return {
        p.relative_to(root).as_posix(): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


class Server:
    """A loopback HTTP server for one payload, with Range support and a one-time cut."""

    def __init__(self, payload: bytes) -> None:
        self.payload = payload
        self.cut_after: int | None = (
            None  # serve only this many bytes once, then drop the connection
        )
        self.ranges: list[str | None] = []
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: object) -> None:
                pass

            def do_GET(self) -> None:
                header = self.headers.get("Range")
                server.ranges.append(header)
                start = int(header.split("=")[1].rstrip("-")) if header else 0
                body = server.payload[start:]
                self.send_response(206 if header else 200)
                self.send_header("Content-Length", str(len(body)))
                if header:
                    self.send_header(
                        "Content-Range",
                        f"bytes {start}-{len(server.payload) - 1}/{len(server.payload)}",
                    )
                self.end_headers()
                if server.cut_after is not None:
                    self.wfile.write(body[: server.cut_after])
                    server.cut_after = None
                    self.wfile.flush()
                    self.connection.shutdown(socket.SHUT_RDWR)
                    return
                self.wfile.write(body)

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/data/file.hdf5"
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()


def sets(*pairs: str) -> list[str]:
    """["--set", pair, ...] for each key=value pair."""
    return [arg for pair in pairs for arg in ("--set", pair)]


SMALL_RUN = ("batch_size=16", "val_every=5", "checkpoint_every=5")
TINY_PRIOR = sets("horizon=8", "channels=8", "dim_mults=[1, 2]", "diffusion_steps=10", *SMALL_RUN)
TINY_SKILLS = sets(
    "channels=8",
    "dim_mults=[1, 2]",
    *SMALL_RUN,
    "disc_hidden=16",
    "target_steps=2",
    "idm_steps=20",
    "bank_states=64",
)


def random_throughout(module: Any) -> Any:
    """An untrained torch module with its zero-initialised weights (a policy's output
    layer) drawn at random too, so what it writes depends on every input."""
    for weights in module.parameters():
        if not weights.any():
            weights.data.normal_(0.0, 0.1)
    return module
