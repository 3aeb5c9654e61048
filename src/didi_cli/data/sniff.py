"""What a file is, from its first bytes, so a wrong ``--from`` file is named for what it is
(a Parquet file, a pickle, CSV text) with the fix, not reported as a damaged HDF5 file."""

from __future__ import annotations

import re
import struct
import zipfile
from pathlib import Path

from didi_cli.errors import DataError

HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
D4RL_FIX = (
    "save the arrays in a D4RL-layout HDF5 file (observations, actions, terminals, "
    "timeouts and optionally rewards at its root, e.g. with h5py)"
)
_HEAD = 4096


def is_hdf5(path: Path) -> bool:
    """HDF5 puts its signature at byte 0, or after a user block of 512 * 2^k bytes."""
    size = path.stat().st_size
    with path.open("rb") as f:
        offset = 0
        while offset + len(HDF5_SIGNATURE) <= size:
            f.seek(offset)
            if f.read(len(HDF5_SIGNATURE)) == HDF5_SIGNATURE:
                return True
            offset = 512 if offset == 0 else offset * 2
    return False


def is_npz(path: Path) -> bool:
    try:
        with zipfile.ZipFile(path) as archive:
            names = [n for n in archive.namelist() if not n.endswith("/")]
    except (zipfile.BadZipFile, OSError):
        return False
    return bool(names) and all(n.endswith(".npy") for n in names)


def describe(path: Path) -> tuple[str, str] | None:
    """(what the file is, how to get didi something it reads) for a file that is not
    HDF5 and is recognisable; None for HDF5 or for bytes nothing recognises."""
    if is_hdf5(path):
        return None
    with path.open("rb") as f:
        head = f.read(_HEAD)
    if not head:
        return "empty (0 bytes)", "download or export it again"
    if head.startswith(b"PAR1"):
        return "a Parquet file", (
            "didi reads Parquet inside a LeRobot dataset: pass the dataset directory "
            "(the one holding meta/info.json)"
        )
    if head.startswith(b"ARROW1"):
        return "an Arrow IPC file", (
            "didi reads Arrow inside a Minari dataset: pass the dataset directory "
            "(the one holding data/metadata.json)"
        )
    if head.startswith((b"PK\x03\x04", b"PK\x05\x06")):
        if is_npz(path):
            return "a NumPy .npz archive", D4RL_FIX
        return "a zip archive", "unzip it and pass the file inside, or --format zarr for a zarr zip"
    if head.startswith(b"\x93NUMPY"):
        return "a NumPy .npy array", D4RL_FIX
    if len(head) > 1 and head[0] == 0x80 and 2 <= head[1] <= 5:
        return "a Python pickle", "didi never unpickles data (it can run code): " + D4RL_FIX
    if head.startswith(b"\x1f\x8b"):
        return "a gzip file", "decompress it first (gunzip) and pass the file inside"
    if _is_tfrecord(head, path.stat().st_size):
        return "a TFRecord file (TensorFlow / RLDS)", "export the episodes first: " + D4RL_FIX
    text = _as_text(head)
    if text is not None:
        return _describe_text(path, text)
    return None


def not_format(path: Path, expected: str) -> DataError:
    """The error for a file that is not ``expected``: named for what it is where the bytes
    say, else the generic damaged-file error."""
    found = describe(path)
    if found is None:
        return DataError(
            f"{path} is not a readable {expected}",
            hint="the file is truncated or corrupt: download or export it again",
        )
    what, fix = found
    return DataError(f"{path} is not {expected} (it is {what})", hint=fix)


def require_hdf5(path: Path) -> None:
    """Refuses a file that is recognisably something else; a damaged HDF5 file is left to
    h5py, which says how it is damaged."""
    if not path.exists():
        raise DataError(f"file not found: {path}", hint="check the --from path")
    if path.is_file() and describe(path) is not None:
        raise not_format(path, "a readable HDF5 file")


# an object, or an array of values; TOML's [table] and [[array]] headers are not JSON
_JSON_START = re.compile(r'\s*(\{\s*["}]|(\[\s*)+([{"\]\-0-9]|true|false|null))')


def _describe_text(path: Path, text: str) -> tuple[str, str]:
    if _JSON_START.match(text):
        if path.name == "info.json" and path.parent.name == "meta":
            return "LeRobot's meta/info.json", f"pass the dataset directory {path.parent.parent}"
        if path.name == "metadata.json" and path.parent.name == "data":
            return "Minari's data/metadata.json", f"pass the dataset directory {path.parent.parent}"
        return "JSON text", D4RL_FIX
    first = text.splitlines()[0] if text.splitlines() else ""
    if "," in first or "\t" in first:
        return "CSV text", D4RL_FIX
    return "a text file", D4RL_FIX


def _as_text(head: bytes) -> str | None:
    if b"\0" in head:
        return None
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError as exc:
        if exc.start < len(head) - 4:  # only a character cut at the end of the sample
            return None
        text = head[: exc.start].decode("utf-8")
    printable = sum(ch.isprintable() or ch in "\r\n\t" for ch in text)
    return text if text and printable >= 0.95 * len(text) else None


def _is_tfrecord(head: bytes, size: int) -> bool:
    """A TFRecord starts with a uint64 record length and the masked CRC-32C of those 8
    bytes; a random file matches that with odds of 1 in 2^32."""
    if len(head) < 16:
        return False
    (length,) = struct.unpack("<Q", head[:8])
    (crc,) = struct.unpack("<I", head[8:12])
    return length + 16 <= size and crc == _masked_crc32c(head[:8])


def _crc32c_table() -> list[int]:
    table = []
    for n in range(256):
        c = n
        for _ in range(8):
            c = (c >> 1) ^ 0x82F63B78 if c & 1 else c >> 1
        table.append(c)
    return table


_CRC32C = _crc32c_table()


def _masked_crc32c(data: bytes) -> int:
    crc = 0xFFFFFFFF
    for byte in data:
        crc = _CRC32C[(crc ^ byte) & 0xFF] ^ (crc >> 8)
    crc ^= 0xFFFFFFFF
    return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF
