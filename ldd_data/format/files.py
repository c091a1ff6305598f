"""Small file-system helpers: checksums, atomic writes, and the errors that name a file."""
from __future__ import annotations

import errno
import hashlib
import json
import os
from pathlib import Path
from typing import Any


class DatasetError(Exception):
    """A dataset that cannot be read or written as asked; the message names the file."""


class WriterError(DatasetError):
    """A write the writer refuses (wrong use, or a dataset it cannot add to)."""


# OS errors that are about where we write, never about an input: they stop a run instead of failing
# one input after the other
WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS})


class WriteFailed(OSError):
    """Writing a shard in the writer's thread failed for another reason than a full or read-only
    disk (those errors are raised as they are): the writer takes nothing more, and an ingest stops
    as for a full disk. What was committed before stays as it was."""


def is_write_error(e: BaseException) -> bool:
    """An error no later source would fare better with: the disk is full or read-only, or the
    writer's thread failed to write a shard (it then takes nothing more)."""
    return isinstance(e, WriteFailed) or (isinstance(e, OSError) and e.errno in WRITE_ERRNOS)


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def checksum(data: bytes) -> dict[str, Any]:
    """A manifest's entry for a file holding ``data``: {"sha256", "bytes"}."""
    return {"sha256": sha256_bytes(data), "bytes": len(data)}


def sha256_file(path: str | os.PathLike, bufsize: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(bufsize):
            h.update(chunk)
    return h.hexdigest()


def fsync_dir(path: str | os.PathLike) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_bytes_durable(path: Path, data: bytes) -> None:
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that a reader sees the old or the new file, never a mix."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    write_bytes_durable(tmp, data)
    os.replace(tmp, path)
    fsync_dir(path.parent)


_TEXT = json.JSONEncoder(ensure_ascii=False)  # one encoder: json.dumps with options makes one per call
_COMPACT = json.JSONEncoder(ensure_ascii=False, separators=(",", ":"))


def compact_json(obj: Any) -> str:
    """``obj`` as JSON for machines only (shard statistics): no indentation, no spaces."""
    return _COMPACT.encode(obj)


def readable_json(obj: Any) -> str:
    """``obj`` as JSON a person can read: each entry of the top level, and of each object or list
    under it (a manifest's files, shards, sources), on a line of its own, anything deeper compact.
    Python's encoder indents only in Python (its C encoder ignores ``indent``), ~5x as slow, and a
    manifest is written again at every commit."""
    dumps = _TEXT.encode

    def key(k: Any) -> str:  # as json writes a key that is not a string (1 -> "1")
        return dumps(k) if isinstance(k, str) else dumps({k: 0})[1:-4]

    def block(v: Any, pad: str) -> str:
        if isinstance(v, dict) and v:
            inner = f",\n{pad} ".join(f"{key(k)}: {dumps(x)}" for k, x in v.items())
            return f"{{\n{pad} {inner}\n{pad}}}"
        if isinstance(v, list) and v:
            return f"[\n{pad} " + f",\n{pad} ".join(dumps(x) for x in v) + f"\n{pad}]"
        return dumps(v)

    if not isinstance(obj, dict) or not obj:
        return dumps(obj)
    return "{\n" + ",\n".join(f" {key(k)}: {block(v, ' ')}" for k, v in obj.items()) + "\n}"


def atomic_write_json(path: Path, obj: Any, compact: bool = False) -> None:
    """``compact`` for machine-only files (shard statistics): no indentation, no spaces; otherwise
    ``readable_json``."""
    text = compact_json(obj) if compact else readable_json(obj)
    atomic_write_bytes(path, (text + "\n").encode())


def read_json(path: Path) -> Any:
    try:
        with open(path, "rb") as f:
            return json.loads(f.read().decode("utf-8"))
    except FileNotFoundError:
        raise DatasetError(f"{path}: missing") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"{path}: not valid JSON ({e})") from None
