"""Downloads against a loopback HTTP server: resume after a cut, checksum refusal, no network."""

from __future__ import annotations

import hashlib
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest

from didi_cli.data.download import download
from didi_cli.errors import IntegrityError, NetworkError
from helpers import Server


@pytest.fixture
def server() -> Iterator[Server]:
    s = Server(bytes(range(256)) * 2000)
    yield s
    s.httpd.shutdown()


def test_resume_after_cut(server: Server, tmp_path: Path) -> None:
    digest = hashlib.sha256(server.payload).hexdigest()
    server.cut_after = 100_000
    with pytest.raises(NetworkError, match="cut after 100000"):
        download(server.url, tmp_path, filename="file.hdf5", sha256=digest, from_hint="use --from")
    assert (tmp_path / "file.hdf5.part").stat().st_size == 100_000
    assert not (tmp_path / "file.hdf5").exists()  # nothing under the final name
    got = download(
        server.url, tmp_path, filename="file.hdf5", sha256=digest, from_hint="use --from"
    )
    assert server.ranges == [None, "bytes=100000-"]
    assert got.path.read_bytes() == server.payload and not got.recorded
    assert not (tmp_path / "file.hdf5.part").exists()
    # a finished, verified file is reused without asking the server again
    download(server.url, tmp_path, filename="file.hdf5", sha256=digest, from_hint="use --from")
    assert len(server.ranges) == 2


def test_checksum_mismatch_is_refused(server: Server, tmp_path: Path) -> None:
    with pytest.raises(IntegrityError, match="checksum mismatch"):
        download(
            server.url, tmp_path, filename="file.hdf5", sha256="0" * 64, from_hint="use --from"
        )
    assert list(tmp_path.iterdir()) == []


def test_unknown_checksum_is_recorded_then_enforced(server: Server, tmp_path: Path) -> None:
    first = download(server.url, tmp_path, filename="file.hdf5", from_hint="use --from")
    assert first.recorded and first.sha256 == hashlib.sha256(server.payload).hexdigest()
    (tmp_path / "file.hdf5").unlink()
    server.payload = b"something else"
    with pytest.raises(IntegrityError):
        download(server.url, tmp_path, filename="file.hdf5", from_hint="use --from")


def test_no_network_names_from(tmp_path: Path) -> None:
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(NetworkError, match=r"cannot reach 127\.0\.0\.1") as info:
        download(
            f"http://127.0.0.1:{port}/x.hdf5",
            tmp_path,
            filename="x.hdf5",
            from_hint="run `didi fetch-data x --from PATH`",
        )
    assert "--from PATH" in str(info.value)
