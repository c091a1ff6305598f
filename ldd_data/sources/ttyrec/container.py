"""Reading ttyrec containers: compression, format version, and a streamed record sequence.

Why this is its own layer: a ttyrec is only a sequence of ``(time, bytes)`` records, but the real
files come plain, bz2- or gzip-compressed, in three header layouts, split over several parts, and
sometimes damaged. Everything that can go wrong with the *container* is decided here, with one
exception type that names the file and the byte offset, so the terminal layer only ever sees good
records.

Formats (detected from the bytes, never from the file name):

* v1 (public servers, ``ttyrec``): records of a 12-byte header ``<iii`` = seconds, microseconds,
  payload length, followed by that many bytes of terminal output.
* v2 / v3 (NLE's recorder): a 13-byte header, the same three ints plus one channel byte.
  Channel 0 is terminal output, channel 1 one keypress byte, channel 2 (v3 only) the in-game score
  as a little-endian int32.

Memory stays bounded whatever the file size: the decompressed stream is read in 64 KiB chunks and
records are yielded one by one; a record may not claim more than ``max_record_bytes`` (16 MiB by
default; real records are a few KiB), so a corrupt header claiming 2 GiB is an error, never an
allocation. Damage raises :class:`TtyrecError` at the point where it is found, after every record
before it has been yielded.
"""
from __future__ import annotations

import bz2
import gzip
import lzma
import os
import struct
import zlib
from dataclasses import dataclass
from typing import IO, Iterable, Iterator, NamedTuple, Sequence

__all__ = ["TtyrecError", "TtyrecInfo", "Record", "detect", "iter_records", "iter_parts",
           "open_decompressed", "MAX_RECORD_BYTES", "CH_OUTPUT", "CH_KEY", "CH_SCORE"]

CH_OUTPUT, CH_KEY, CH_SCORE = 0, 1, 2
MAX_RECORD_BYTES = 16 << 20
CHUNK = 64 << 10
DETECT_BYTES = 64 << 10  # how much of the decompressed stream format detection looks at
DETECT_RECORDS = 256

_HDR = struct.Struct("<iii")
_HDR_NLE = struct.Struct("<iiiB")


class TtyrecError(Exception):
    """A ttyrec that cannot be read: the message names the file, the offset and what is wrong.

    Attributes: ``path``, ``reason``, ``offset`` (byte offset in the *decompressed* stream, or None),
    ``record`` (index of the record in its file, or None). The terminal decoder adds ``frames``:
    how many frames it had yielded before the damage.
    """

    def __init__(self, path, reason: str, offset: int | None = None, record: int | None = None):
        self.path, self.reason, self.offset, self.record = str(path), reason, offset, record
        self.frames: int | None = None
        where = []
        if record is not None:
            where.append(f"record {record}")
        if offset is not None:
            where.append(f"byte {offset} of the decompressed stream")
        super().__init__(f"{self.path}: {reason}" + (f" (at {', '.join(where)})" if where else ""))


@dataclass(frozen=True)
class TtyrecInfo:
    path: str
    compression: str  # "none", "bz2", "gzip" or "xz"
    version: int      # 1, 2 or 3


class Record(NamedTuple):
    """One record. ``channel`` is 0 for terminal output (always 0 in v1); ``part`` is the index of
    the part file it came from (0 for a single file)."""

    sec: int
    usec: int
    channel: int
    data: bytes
    part: int = 0

    @property
    def timestamp(self) -> float:
        return self.sec + self.usec * 1e-6


# ---- decompression ---------------------------------------------------------------------------------

def _compression_of(head: bytes) -> str:
    if head.startswith(b"BZh"):
        return "bz2"
    if head.startswith(b"\x1f\x8b"):
        return "gzip"
    if head.startswith(b"\xfd7zXZ\x00"):
        return "xz"
    return "none"


def open_decompressed(path) -> tuple[IO[bytes], str]:
    """Open ``path`` and return (binary stream of the decompressed bytes, compression name)."""
    path = os.fspath(path)
    try:
        with open(path, "rb") as f:
            head = f.read(6)
    except OSError as e:
        raise TtyrecError(path, f"cannot open: {e.strerror or e}") from e
    kind = _compression_of(head)
    opener = {"bz2": bz2.open, "gzip": gzip.open, "xz": lzma.open, "none": open}[kind]
    return opener(path, "rb"), kind


_DECOMPRESS_ERRORS = (OSError, EOFError, zlib.error, lzma.LZMAError, ValueError)


class _Reader:
    """Chunked reads that turn decompression failures into TtyrecError."""

    __slots__ = ("f", "path", "kind", "eof")

    def __init__(self, f, path: str, kind: str):
        self.f, self.path, self.kind, self.eof = f, path, kind, False

    def read(self, n: int, offset: int) -> bytes:
        if self.eof:
            return b""
        try:
            b = self.f.read(n)
        except EOFError as e:
            raise TtyrecError(self.path, f"the {self.kind} stream is truncated ({e})", offset) from e
        except _DECOMPRESS_ERRORS as e:
            raise TtyrecError(self.path, f"corrupt {self.kind} data ({e})", offset) from e
        if not b:
            self.eof = True
        return b


# ---- format detection ----------------------------------------------------------------------------

def _parse_prefix(buf: bytes, nle: bool, max_record: int) -> tuple[int, bool, bool]:
    """Parse as many whole records of ``buf`` as possible under one header layout.

    Returns (records parsed, consistent, saw a score record). Inconsistent means a header that
    no real file has: negative or oversized length, microseconds outside [0, 1e6), an unknown
    channel, or a keypress/score record of the wrong size.
    """
    hdr = _HDR_NLE if nle else _HDR
    pos, n, scores, size = 0, 0, False, len(buf)
    while pos + hdr.size <= size and n < DETECT_RECORDS:
        if nle:
            sec, usec, ln, ch = hdr.unpack_from(buf, pos)
            if ch > 2 or (ch == CH_KEY and ln != 1) or (ch == CH_SCORE and ln != 4):
                return n, False, scores
            scores = scores or ch == CH_SCORE
        else:
            sec, usec, ln = hdr.unpack_from(buf, pos)
        if ln < 0 or ln > max_record or not 0 <= usec < 1_000_000:
            return n, False, scores
        end = pos + hdr.size + ln
        if end > size:
            break
        pos, n = end, n + 1
    return n, True, scores


def _decide_version(buf: bytes, complete: bool, max_record: int) -> int | None:
    """v1 or NLE (2/3) for a stream starting with ``buf`` (``complete``: buf is the whole stream).

    Each layout is tried on the prefix; a layout under which some header is impossible is out.
    Of the rest, one that explains the whole (complete) stream exactly wins, then the one that
    parses more records, then v1. A stream whose first record is already cut short is read as the
    layout whose first header is consistent, so the reader reports the truncation itself.
    """
    cands = []
    for nle in (False, True):
        n, ok, scores = _parse_prefix(buf, nle, max_record)
        if not ok:
            continue
        hdr = _HDR_NLE if nle else _HDR
        pos = 0
        for _ in range(n):
            pos += hdr.size + hdr.unpack_from(buf, pos)[2]
        exact = complete and pos == len(buf)
        version = (3 if scores else 2) if nle else 1
        cands.append((exact, n, -version, version))
    if not cands:
        return None
    cands.sort(reverse=True)
    return cands[0][3]


def detect(path, max_record_bytes: int = MAX_RECORD_BYTES) -> TtyrecInfo:
    """Compression and format version of ``path``, from its bytes."""
    f, kind = open_decompressed(path)
    with f:
        r = _Reader(f, os.fspath(path), kind)
        buf = _read_prefix(r)
    return TtyrecInfo(os.fspath(path), kind, _version_or_raise(os.fspath(path), buf, r.eof,
                                                                  max_record_bytes))


def _read_prefix(r: _Reader) -> bytes:
    parts, size = [], 0
    while size < DETECT_BYTES:
        b = r.read(DETECT_BYTES - size, size)
        if not b:
            break
        parts.append(b)
        size += len(b)
    return b"".join(parts)


def _version_or_raise(path: str, buf: bytes, complete: bool, max_record: int) -> int:
    if not buf:
        raise TtyrecError(path, "empty file: no records")
    v = _decide_version(buf, complete, max_record)
    if v is None:
        if len(buf) < _HDR.size:
            raise TtyrecError(path, f"truncated: {len(buf)} bytes, shorter than one record header", 0)
        sec, usec, ln = _HDR.unpack_from(buf, 0)
        raise TtyrecError(path, "not a ttyrec (v1, v2 or v3): the first header does not parse "
                                f"(sec={sec}, usec={usec}, length={ln})", 0, 0)
    return v


# ---- records -------------------------------------------------------------------------------------

def _iter_tuples(path, version: int | None = None, max_record_bytes: int = MAX_RECORD_BYTES,
                 info_out: list | None = None) -> Iterator[tuple[int, int, int, bytes]]:
    """Records of one file as plain tuples ``(sec, usec, channel, data)`` (the fast path)."""
    path = os.fspath(path)
    f, kind = open_decompressed(path)
    with f:
        r = _Reader(f, path, kind)
        buf = _read_prefix(r)
        v = version or _version_or_raise(path, buf, r.eof, max_record_bytes)
        if info_out is not None:
            info_out.append(TtyrecInfo(path, kind, v))
        nle = v > 1
        hdr = _HDR_NLE if nle else _HDR
        hsize = hdr.size
        unpack = hdr.unpack_from
        pos = 0        # position of the next record in buf
        base = 0       # stream offset of buf[0]
        index = 0
        while True:
            avail = len(buf) - pos
            if avail < hsize:
                more = r.read(CHUNK, base + len(buf))
                if not more:
                    if avail == 0:
                        return
                    raise TtyrecError(path, f"truncated record header: {avail} of {hsize} bytes",
                                      base + pos, index)
                buf = buf[pos:] + more
                base += pos
                pos = 0
                continue
            if nle:
                sec, usec, ln, ch = unpack(buf, pos)
                if ch > 2:
                    raise TtyrecError(path, f"unknown channel {ch} in a v{v} header", base + pos, index)
                if (ch == CH_KEY and ln != 1) or (ch == CH_SCORE and ln != 4):
                    raise TtyrecError(path, f"channel {ch} record of {ln} bytes (expected "
                                            f"{1 if ch == CH_KEY else 4})", base + pos, index)
            else:
                sec, usec, ln = unpack(buf, pos)
                ch = 0
            if ln < 0:
                raise TtyrecError(path, f"negative payload length {ln}", base + pos, index)
            if ln > max_record_bytes:
                raise TtyrecError(path, f"header claims a {ln}-byte payload, more than the "
                                        f"{max_record_bytes}-byte limit (corrupt header?)",
                                  base + pos, index)
            if not 0 <= usec < 1_000_000:
                raise TtyrecError(path, f"corrupt header: microseconds {usec} out of range",
                                  base + pos, index)
            start = pos + hsize
            end = start + ln
            if end > len(buf):
                # Payload spans chunks: read exactly what is missing (bounded by ln).
                parts = [buf[pos:]]
                have = len(buf) - pos
                need = hsize + ln
                while have < need:
                    more = r.read(max(CHUNK, need - have), base + pos + have)
                    if not more:
                        raise TtyrecError(path, f"truncated payload: {have - hsize} of {ln} bytes",
                                          base + pos, index)
                    parts.append(more)
                    have += len(more)
                base += pos
                buf = b"".join(parts)
                pos, start, end = 0, hsize, hsize + ln
            yield sec, usec, ch, buf[start:end]
            pos = end
            index += 1


def iter_records(path, version: int | None = None,
                 max_record_bytes: int = MAX_RECORD_BYTES) -> Iterator[Record]:
    """Stream the records of one ttyrec file (plain, .bz2, .gz or .xz; v1, v2 or v3)."""
    for sec, usec, ch, data in _iter_tuples(path, version, max_record_bytes):
        yield Record(sec, usec, ch, data, 0)


def iter_parts(paths: Sequence | Iterable, version: int | None = None,
               max_record_bytes: int = MAX_RECORD_BYTES) -> Iterator[Record]:
    """One continuous record stream for a game recorded in several part files, in the given order.

    ``Record.part`` tells which part each record came from. Every part is detected on its own.
    A damaged part raises TtyrecError naming that part, after the records before it.
    """
    if isinstance(paths, (str, bytes, os.PathLike)):
        paths = [paths]
    for i, p in enumerate(paths):
        for sec, usec, ch, data in _iter_tuples(p, version, max_record_bytes):
            yield Record(sec, usec, ch, data, i)
