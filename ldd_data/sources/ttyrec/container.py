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
parsed into blocks of records (``iter_blocks``; headers are parsed by the compiled twin of
``_parse_py`` when Numba is installed); ``iter_records`` yields them one by one. A record may not
claim more than ``max_record_bytes`` (16 MiB by default; real records are a few KiB), so a
corrupt header claiming 2 GiB is an error, never an allocation. Decompressing ahead in a second
thread (``prefetch``) holds at most ``PREFETCH_MAX_HELD`` decompressed bytes, so a tiny archive that
expands to gigabytes is read in bounded memory too. Damage raises
:class:`TtyrecError` at the point where it is found, after every record before it.
"""
from __future__ import annotations

import bz2
import gzip
import lzma
import os
import struct
import zlib
from dataclasses import dataclass

import numpy as np
from collections.abc import Iterable, Iterator, Sequence
from typing import IO, Any, NamedTuple

__all__ = ["TtyrecError", "TtyrecInfo", "Record", "RecordBlock", "detect", "iter_records",
           "iter_parts", "iter_blocks", "open_decompressed", "MAX_RECORD_BYTES", "CH_OUTPUT",
           "CH_KEY", "CH_SCORE"]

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
    """Open ``path`` and return (binary stream of the decompressed bytes, compression name).
    A file handed to ``prefetch`` is served from the bytes decompressed in the background."""
    path = os.fspath(path)
    ahead = _take_prefetched(path)
    if ahead is not None:
        kind, chunks, rest = ahead
        return _AheadStream(chunks, rest), kind
    try:
        with open(path, "rb") as f:
            head = f.read(6)
    except OSError as e:
        raise TtyrecError(path, f"cannot open: {e.strerror or e}") from e
    kind = _compression_of(head)
    return _OPENERS[kind](path, "rb"), kind


_OPENERS = {"bz2": bz2.open, "gzip": gzip.open, "xz": lzma.open, "none": open}


_DECOMPRESS_ERRORS = (OSError, EOFError, zlib.error, lzma.LZMAError, ValueError)

# ---- decompressing ahead ---------------------------------------------------------------------------
# bz2, zlib and lzma release the GIL while they decompress, so a second thread can decompress the next
# files while this one decodes: ``prefetch(paths)`` queues them, and ``open_decompressed`` takes the
# result. The thread reads each file through the same stream class the foreground would use
# (BZ2File, GzipFile, LZMAFile: concatenated streams, trailing junk and errors handled the same way),
# in pieces, and stops once it holds PREFETCH_MAX_HELD decompressed bytes: the foreground then serves
# those and reads on from the same open stream, so a small bz2 that expands to gigabytes costs at
# most that much memory. A file that fails to decompress before the cap is read again the usual way,
# so the bytes and any error are exactly what they would be without the prefetch.
PREFETCH_MAX_COMPRESSED = 8 << 20  # compressed bytes queued per prefetch call (files past it: foreground)
PREFETCH_MAX_HELD = 64 << 20  # decompressed bytes the thread holds per prefetch call, whatever the ratio
AHEAD_CHUNK = 1 << 20
_prefetched: dict[str, Any] = {}  # path -> Future of (compression, chunks, rest stream or None) or None
_prefetch_pool: list = [None, None]  # (pid, executor): a forked worker starts its own thread


def _decompress_ahead(path: str, room: list[int]):
    """(compression, decompressed chunks, the open stream when ``room`` ran out before its end) or None.

    ``room``: decompressed bytes this prefetch call may still hold (shared by its files)."""
    try:
        with open(path, "rb") as f:
            kind = _compression_of(f.read(6))
        if kind == "none":  # nothing to do ahead
            return None
        stream = _OPENERS[kind](path, "rb")
        try:
            chunks = []
            while room[0] > 0:
                b = stream.read(min(AHEAD_CHUNK, room[0]))
                if not b:
                    stream.close()
                    return kind, chunks, None
                chunks.append(b)
                room[0] -= len(b)
            return kind, chunks, stream
        except BaseException:
            stream.close()
            raise
    except Exception:  # read it again in the foreground, which reports the problem
        return None


class _AheadStream:
    """The bytes the prefetch thread decompressed, then the rest of the file from the stream it had open."""

    def __init__(self, chunks: list[bytes], rest):
        self._chunks, self._i, self._off, self._rest = chunks, 0, 0, rest

    def read(self, n: int = -1) -> bytes:
        out, want = [], n if n >= 0 else 1 << 62
        while want > 0 and self._i < len(self._chunks):
            c = self._chunks[self._i]
            take = min(want, len(c) - self._off)
            out.append(c if take == len(c) else memoryview(c)[self._off:self._off + take])
            self._off += take
            want -= take
            if self._off == len(c):
                self._chunks[self._i] = b""  # served: let it go
                self._i, self._off = self._i + 1, 0
        if want > 0 and self._rest is not None:
            out.append(self._rest.read(want if n >= 0 else -1))
        if len(out) == 1 and isinstance(out[0], bytes):
            return out[0]
        return b"".join(out)

    def close(self) -> None:
        self._chunks = []
        if self._rest is not None:
            self._rest.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def prefetch(paths: Iterable) -> None:
    """Start decompressing ``paths`` in a background thread (one per process), for a later
    ``open_decompressed`` of each; those past PREFETCH_MAX_COMPRESSED compressed bytes in all are left
    to be read as usual, and the thread holds at most PREFETCH_MAX_HELD decompressed bytes of them.
    Uses a second thread: call it only where that is wanted."""
    from concurrent.futures import ThreadPoolExecutor
    pid, pool = _prefetch_pool
    if pool is None or pid != os.getpid():
        pool = ThreadPoolExecutor(1, thread_name_prefix="ttyrec-prefetch")
        _prefetch_pool[:] = [os.getpid(), pool]
        _prefetched.clear()  # futures inherited over a fork never complete here
    room = PREFETCH_MAX_COMPRESSED
    held = [PREFETCH_MAX_HELD]
    for p in map(os.fspath, paths):
        try:
            room -= os.path.getsize(p)
        except OSError:
            return
        if room < 0:
            return
        if p not in _prefetched:
            _prefetched[p] = pool.submit(_decompress_ahead, p, held)


def _take_prefetched(path: str):
    fut = _prefetched.pop(path, None)
    return None if fut is None else fut.result()


def _close_ahead(fut) -> None:
    if fut.cancelled():
        return
    ahead = fut.result()
    if ahead is not None and ahead[2] is not None:
        ahead[2].close()


def forget_prefetched(paths: Iterable | None = None) -> None:
    """Drop what was prefetched for ``paths`` (default: everything) and not used."""
    for p in list(_prefetched) if paths is None else map(os.fspath, paths):
        fut = _prefetched.pop(p, None)
        if fut is not None and not fut.cancel():
            fut.add_done_callback(_close_ahead)  # a stream left open at the cap is closed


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

def _parse_prefix(buf: bytes, nle: bool, max_record: int) -> tuple[int, bool, bool, int]:
    """Parse as many whole records of ``buf`` as possible under one header layout.

    Returns (records parsed, stopped at an impossible header, saw a score record, bytes used).
    Impossible means a header no real file has: negative or oversized length, microseconds
    outside [0, 1e6), an unknown channel, or a keypress/score record of the wrong size.
    """
    hdr = _HDR_NLE if nle else _HDR
    pos, n, scores, size = 0, 0, False, len(buf)
    while pos + hdr.size <= size and n < DETECT_RECORDS:
        if nle:
            sec, usec, ln, ch = hdr.unpack_from(buf, pos)
            if ch > 2 or (ch == CH_KEY and ln != 1) or (ch == CH_SCORE and ln != 4):
                return n, True, scores, pos
            scores = scores or ch == CH_SCORE
        else:
            sec, usec, ln = hdr.unpack_from(buf, pos)
        if ln < 0 or ln > max_record or not 0 <= usec < 1_000_000:
            return n, True, scores, pos
        end = pos + hdr.size + ln
        if end > size:
            break
        pos, n = end, n + 1
    return n, False, scores, pos


def _decide_version(buf: bytes, complete: bool, max_record: int) -> int | None:
    """v1 or NLE (2/3) for a stream starting with ``buf`` (``complete``: buf is the whole stream).

    Each layout is parsed over the prefix. The layout that explains more whole records wins
    (a damaged file still has its good records first: the reader then reports the damage where
    it is); then one that explains a complete stream exactly; then v1. A layout whose very first
    header is impossible is out, so random bytes are "not a ttyrec".
    """
    cands = []
    for nle in (False, True):
        n, bad, scores, used = _parse_prefix(buf, nle, max_record)
        if n == 0 and bad:
            continue
        exact = complete and not bad and used == len(buf)
        version = (3 if scores else 2) if nle else 1
        cands.append((n, exact, -version, version))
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


# ---- records ------------------------------------------------------------------------------------

@dataclass
class RecordBlock:
    """Consecutive records of one file, parsed together (the decoder's unit of work).

    ``buf`` holds the decompressed bytes; record j's payload is ``buf[start[j]:end[j]]``.
    ``first`` is the index of the first record in its file, ``base`` the stream offset of
    ``buf[0]``, ``part`` the part index in a multi-part game.
    """

    sec: np.ndarray      # int64
    usec: np.ndarray     # int64
    channel: np.ndarray  # uint8
    start: np.ndarray    # int64
    end: np.ndarray      # int64
    buf: bytes
    first: int = 0
    base: int = 0
    part: int = 0

    def __len__(self) -> int:
        return len(self.sec)

    def data(self, j: int) -> bytes:
        return self.buf[self.start[j]:self.end[j]]

    @property
    def payload_bytes(self) -> int:
        return int((self.end - self.start).sum())


# Header problems, as codes shared by the Python and the compiled parser.
_OK, _E_NEG, _E_BIG, _E_USEC, _E_CHAN, _E_CHLEN = 0, 1, 2, 3, 4, 5
BLOCK_RECORDS = 4096


def _parse_py(buf: bytes, pos: int, nle: bool, max_record: int, cap: int, out) -> tuple[int, int, int]:
    """Parse whole records from buf[pos:] into ``out`` (sec, usec, ch, start, end arrays).

    Returns (records parsed, position after them, problem code of the record at that position).
    """
    sec_a, usec_a, ch_a, st_a, en_a = out
    hdr = _HDR_NLE if nle else _HDR
    hs = hdr.size
    size = len(buf)
    n = 0
    while n < cap and size - pos >= hs:
        if nle:
            sec, usec, ln, ch = hdr.unpack_from(buf, pos)
        else:
            sec, usec, ln = hdr.unpack_from(buf, pos)
            ch = 0
        if ln < 0:
            return n, pos, _E_NEG
        if ln > max_record:
            return n, pos, _E_BIG
        if not 0 <= usec < 1_000_000:
            return n, pos, _E_USEC
        if ch > 2:
            return n, pos, _E_CHAN
        if (ch == CH_KEY and ln != 1) or (ch == CH_SCORE and ln != 4):
            return n, pos, _E_CHLEN
        end = pos + hs + ln
        if end > size:
            break
        sec_a[n], usec_a[n], ch_a[n], st_a[n], en_a[n] = sec, usec, ch, pos + hs, end
        pos = end
        n += 1
    return n, pos, _OK


def _parser():
    """The compiled header parser when Numba is there, else the Python one."""
    try:
        from ._kernel import parse_records
    except ImportError:
        return _parse_py

    def parse(buf, pos, nle, max_record, cap, out):
        n, pos, err = parse_records(np.frombuffer(buf, np.uint8), pos, nle, max_record, cap, *out)
        return int(n), int(pos), int(err)
    return parse


def _problem(code: int, buf: bytes, pos: int, nle: bool, max_record: int, v: int) -> str:
    hdr = _HDR_NLE if nle else _HDR
    fields = hdr.unpack_from(buf, pos)
    ln = fields[2]
    if code == _E_NEG:
        return f"negative payload length {ln}"
    if code == _E_BIG:
        return (f"header claims a {ln}-byte payload, more than the {max_record}-byte limit "
                "(corrupt header?)")
    if code == _E_USEC:
        return f"corrupt header: microseconds {fields[1]} out of range"
    if code == _E_CHAN:
        return f"unknown channel {fields[3]} in a v{v} header"
    ch = fields[3]
    return f"channel {ch} record of {ln} bytes (expected {1 if ch == CH_KEY else 4})"


def iter_blocks(path, version: int | None = None, max_record_bytes: int = MAX_RECORD_BYTES,
                info_out: list | None = None, part: int = 0,
                block_records: int = BLOCK_RECORDS) -> Iterator[RecordBlock]:
    """Stream the records of one file as RecordBlocks (at most ``block_records`` records each).

    A damaged file raises TtyrecError after the blocks of every record before the damage.
    """
    path = os.fspath(path)
    parse = _parser()
    f, kind = open_decompressed(path)
    with f:
        r = _Reader(f, path, kind)
        buf = _read_prefix(r)
        v = version or _version_or_raise(path, buf, r.eof, max_record_bytes)
        if info_out is not None:
            info_out.append(TtyrecInfo(path, kind, v))
        nle = v > 1
        hs = (_HDR_NLE if nle else _HDR).size
        pos, base, index = 0, 0, 0
        cap = int(block_records)
        while True:
            room = min(cap, (len(buf) - pos) // hs + 1)  # no more records than the bytes hold
            out = (np.empty(room, np.int64), np.empty(room, np.int64), np.empty(room, np.uint8),
                   np.empty(room, np.int64), np.empty(room, np.int64))
            n, npos, err = parse(buf, pos, nle, max_record_bytes, room, out)
            if n:
                arrays = [a[:n] if 2 * n >= room else a[:n].copy() for a in out]
                yield RecordBlock(*arrays, buf, index, base, part)
                index += n
            if err:
                raise TtyrecError(path, _problem(err, buf, npos, nle, max_record_bytes, v),
                                  base + npos, index)
            pos = npos
            if n == room and room == cap:
                continue
            avail = len(buf) - pos
            need = CHUNK
            if avail >= hs:  # a whole header: read at least what its payload still lacks
                need = max(CHUNK, hs + (_HDR_NLE if nle else _HDR).unpack_from(buf, pos)[2] - avail)
            more = r.read(need, base + len(buf))
            if not more:
                if avail == 0:
                    return
                if avail < hs:
                    raise TtyrecError(path, f"truncated record header: {avail} of {hs} bytes",
                                      base + pos, index)
                ln = (_HDR_NLE if nle else _HDR).unpack_from(buf, pos)[2]
                raise TtyrecError(path, f"truncated payload: {avail - hs} of {ln} bytes",
                                  base + pos, index)
            # keep only the unparsed tail; blocks already yielded hold their own buffer
            parts = [buf[pos:], more]
            have = avail + len(more)
            while have < need and len(more) > 0:
                more = r.read(need - have, base + pos + have)
                parts.append(more)
                have += len(more)
            base += pos
            buf = b"".join(parts)
            pos = 0


def _iter_tuples(path, version: int | None = None, max_record_bytes: int = MAX_RECORD_BYTES,
                 info_out: list | None = None) -> Iterator[tuple[int, int, int, bytes]]:
    """Records of one file as plain tuples ``(sec, usec, channel, data)``."""
    for blk in iter_blocks(path, version, max_record_bytes, info_out):
        buf = blk.buf
        for s, u, c, a, b in zip(blk.sec.tolist(), blk.usec.tolist(), blk.channel.tolist(),
                                 blk.start.tolist(), blk.end.tolist()):
            yield s, u, c, buf[a:b]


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
