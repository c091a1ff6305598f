"""A fast reader for the Zarr v3 arrays our writer makes (one shard, bytes -> blosc, zstd or lz4 -> crc32c).

zarr-python costs ~2 ms per read in its async machinery, which dominates random [T]-step windows.
Our arrays are always one shard with a fixed codec chain, so reading a chunk is: look it up in the
shard index (read once, crc32c-checked), check the chunk's crc32c, decompress. Arrays with any
other layout are read with zarr-python instead (`open_fast` returns None for them).
Spec: Zarr v3 core + the sharding_indexed and crc32c codec specifications. The inner compressor is
the core "blosc" codec around LZ4 (a Blosc frame of LZ4 blocks, see ``chunk_codecs.blosc_streams``),
the core "zstd" codec, or the legacy "numcodecs.lz4" of format 1.1 (zarr-python's name for
numcodecs' LZ4: a 4-byte little-endian decompressed size, then one LZ4 block), chosen per array
when it is written.

Split from the decode threads (``decode_threads``), the codec libraries (``chunk_codecs``) and the
writer (``zarr_write``): this file is the reading thread's side only.
"""
from __future__ import annotations

import json
import os
from collections import OrderedDict
from pathlib import Path

import google_crc32c
import numpy as np
from numcodecs import LZ4, Blosc, Zstd

from . import chunk_codecs
from .chunk_codecs import (BloscUnsupported, blosc_single, blosc_streams, codec_of, ctypes_addr, unshuffle,
                           zstd_content_size)
from .decode_threads import Pending
from .files import DatasetError

EMPTY = np.uint64(2**64 - 1)  # a shard index entry of a chunk that is not stored


def _expected_codecs(meta: dict) -> tuple[list[int], str] | None:
    """(inner chunk shape, one of ``chunk_codecs.CODECS``) when the array has exactly our layout,
    else None."""
    try:
        (shard,) = meta["codecs"]
        cfg = shard["configuration"]
        inner = [c["name"] for c in cfg["codecs"]]
        index = [c["name"] for c in cfg["index_codecs"]]
        little = all(c.get("configuration", {}).get("endian", "little") == "little"
                     for c in cfg["codecs"] + cfg["index_codecs"] if c["name"] == "bytes")
        grid = meta["chunk_grid"]["configuration"]["chunk_shape"]
        codec = codec_of(cfg["codecs"][1], np.dtype(meta["data_type"])) if len(inner) == 3 else None
        if (shard["name"] == "sharding_indexed" and codec is not None and inner[::2] == ["bytes", "crc32c"]
                and index == ["bytes", "crc32c"] and cfg.get("index_location", "end") == "end" and little
                and meta["chunk_key_encoding"]["name"] == "default"
                and meta["chunk_key_encoding"].get("configuration", {}).get("separator", "/") == "/"
                and grid[0] >= meta["shape"][0] and list(grid[1:]) == list(meta["shape"][1:])):
            return list(cfg["chunk_shape"]), codec
    except (KeyError, TypeError, ValueError):
        pass
    return None


class FastShardArray:
    """Read-only slices along the first axis of a one-shard array, with a decoded-chunk cache.

    Chunks are decoded into reused buffers (evicted ones): fresh ~100 KiB buffers cost more in
    page faults than the zstd decode itself.

    Decoding ahead (``plan_ahead``, then ``Pending.submit_groups`` to other threads): the reading
    thread reads and crc-checks each chunk it will need, gives it a buffer of its own and files it
    as pending; a read that reaches a pending chunk waits for it, raises its error (if any) and
    only then caches it, so the cache, the free list and what reads return are exactly what serial
    decoding gives. All bookkeeping stays on the reading thread; decode threads only decompress
    into their own buffers (libzstd / liblz4 through a Numba kernel, without the GIL), and nothing else.
    """

    def __init__(self, path: Path, meta: dict, chunk_shape: list[int], cache_bytes: int = 32 << 20,
                 max_chunks: int | None = None, codec: str = "zstd"):
        self.path = path
        self.shape = tuple(meta["shape"])
        self.dtype = np.dtype(meta["data_type"])
        self.chunk = int(chunk_shape[0])
        self.chunk_shape = tuple(chunk_shape)
        self.fill = meta.get("fill_value", 0)
        self.file = path / "c" / "/".join("0" * len(self.shape))
        self._crc = google_crc32c.value
        self.codec = codec
        self.kind = "zstd" if codec == "zstd" else "lz4"  # the library (and decode kernel) it calls
        self._fallback = {"zstd": Zstd, "lz4": LZ4, "blosc": Blosc}[codec]()  # numcodecs' decoder
        self._fd = None
        self._index = None
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._free: list[np.ndarray] = []  # evicted buffers, decoded into next
        self._pending: dict[int, Pending] = {}  # chunks being decoded ahead
        self._cache_bytes = cache_bytes
        self.max_chunks = max_chunks
        self._nbytes = int(np.prod(self.chunk_shape)) * self.dtype.itemsize

    def _open(self) -> None:
        try:
            self._fd = os.open(self.file, os.O_RDONLY)
        except FileNotFoundError:
            raise DatasetError(f"{self.file}: missing") from None
        n_chunks = -(-self.shape[0] // self.chunk)
        size = os.fstat(self._fd).st_size
        nbytes = n_chunks * 16 + 4
        if size < nbytes:
            raise DatasetError(f"{self.file}: truncated ({size} bytes, the shard index alone needs {nbytes})")
        raw = os.pread(self._fd, nbytes, size - nbytes)
        if self._crc(raw[:-4]) != int.from_bytes(raw[-4:], "little"):
            raise DatasetError(f"{self.file}: shard index fails its crc32c check")
        self._index = np.frombuffer(raw[:-4], "<u8").reshape(n_chunks, 2)
        self._size = size

    def set_cache(self, cache_bytes: int | None = None, max_chunks: int | None = None) -> None:
        """Limit the decoded-chunk cache (bytes and/or chunks; it always keeps one chunk)."""
        if cache_bytes is not None:
            self._cache_bytes = cache_bytes
        self.max_chunks = max_chunks
        self._evict(0)

    def _evict(self, room: int) -> None:
        """Evict least recently used chunks until ``room`` more fit."""
        while self._cache:
            n = len(self._cache) + room
            if n * self._nbytes <= self._cache_bytes and (self.max_chunks is None or n <= self.max_chunks):
                break
            _, old = self._cache.popitem(last=False)
            if len(self._free) < 8:
                self._free.append(old)

    def _buffer(self) -> np.ndarray:
        # chunk buffers never leave this object (every read copies out of them): reuse is safe
        return self._free.pop() if self._free else np.empty(self.chunk_shape, self.dtype)

    def _raw(self, i: int) -> bytes | None:
        """Chunk ``i`` as stored (crc-checked, with its crc tail), None when it is not stored."""
        off, n = self._index[i]
        if off == EMPTY:
            return None
        off, n = int(off), int(n)
        if off + n > self._size or n < 4:
            raise DatasetError(f"{self.file}: chunk {i} lies outside the file (truncated)")
        raw = os.pread(self._fd, n, off)
        if self._crc(raw[:-4]) != int.from_bytes(raw[-4:], "little"):
            raise DatasetError(f"{self.file}: chunk {i} fails its crc32c check (corrupt data)")
        if self.codec == "lz4":  # numcodecs' size header: a wrong one would be a broken writer
            declared = int.from_bytes(raw[:4], "little") if n >= 8 else -1
            if declared != self._nbytes:
                raise DatasetError(f"{self.file}: chunk {i} decompresses to {declared} bytes, "
                                   f"expected {self._nbytes}")
        return raw

    def _lib(self):
        """The loaded library this array's chunks are decoded with (None: numcodecs decodes)."""
        return chunk_codecs.ZSTD if self.kind == "zstd" else chunk_codecs.LZ4

    def _check(self, i: int, r: int, expected: int | None = None) -> None:
        """Raise for what libzstd's ZSTD_decompress (or liblz4's LZ4_decompress_safe) returned for
        chunk ``i``, unless it is ``expected`` bytes (the whole chunk; a Blosc frame's block)."""
        if self.kind == "lz4":
            if r < 0 or r >= 1 << 63:  # negative; from a kernel, as the int64 it was stored as
                raise DatasetError(f"{self.file}: chunk {i} does not decompress (malformed LZ4 block)")
        else:
            _, is_error, error_name = chunk_codecs.ZSTD
            if is_error(r):
                raise DatasetError(f"{self.file}: chunk {i} does not decompress "
                                   f"({error_name(r).decode(errors='replace')})")
        want = self._nbytes if expected is None else expected
        if r != want:
            part = "" if want == self._nbytes else "a Blosc block of "
            raise DatasetError(f"{self.file}: {part}chunk {i} decompresses to {r} bytes, expected {want}")

    def _rows(self, i: int, buf: np.ndarray, raw: bytes):
        """How the library decodes chunk ``i`` (``raw``, as stored) into ``buf``: rows of (dst
        address, capacity, src address, src length), one library call each, and what to do after
        them (a Blosc frame's shuffled bytes to unshuffle into ``buf``: (tmp, type size, block
        size), else None). None for a Blosc frame only the reference decoder reads. Blocks that
        Blosc stored as they are get copied here. The caller keeps ``raw`` alive."""
        src = ctypes_addr(raw)
        if self.codec != "blosc":  # lz4: after numcodecs' size header; both: before the crc tail
            skip = 4 if self.codec == "lz4" else 0
            return [(buf.ctypes.data, self._nbytes, src + skip, len(raw) - 4 - skip)], None
        one = blosc_single(raw, len(raw) - 4, self._nbytes)
        if one is not None:
            return [(buf.ctypes.data, self._nbytes, src + 24, one)], None
        try:
            streams, typesize, blocksize = blosc_streams(raw, len(raw) - 4, self._nbytes)
        except BloscUnsupported:
            return None
        except ValueError as e:
            raise DatasetError(f"{self.file}: chunk {i} {e}") from None
        tmp = np.empty(self._nbytes, np.uint8) if typesize > 1 else None  # one per call: threads
        target = buf.reshape(-1).view(np.uint8) if tmp is None else tmp
        dst = target.ctypes.data
        rows = []
        for s_off, s_len, d_off, d_len in streams:
            if s_len == d_len:
                target[d_off:d_off + d_len] = np.frombuffer(raw, np.uint8, d_len, s_off)
            else:
                rows.append((dst + d_off, d_len, src + s_off, s_len))
        return rows, None if tmp is None else (tmp, typesize, blocksize)

    def _finish(self, post, buf: np.ndarray) -> None:
        """After a chunk's rows: unshuffle a Blosc frame's bytes (``post`` from ``_rows``) into ``buf``."""
        if post is not None:
            tmp, typesize, blocksize = post
            unshuffle(tmp, buf.reshape(-1).view(np.uint8), typesize, blocksize)

    def _decode_rows(self, i: int, buf: np.ndarray, raw: bytes, rows, post) -> None:
        """Decode chunk ``i`` as ``_rows`` planned it, through ctypes (a decode thread without a kernel)."""
        if self.codec != "blosc":  # one call, given ``raw`` as the library's wrapper takes it
            self._decode(i, buf, raw)
            return
        for dst, cap, src, n in rows:
            self._check(i, chunk_codecs.LZ4(src, dst, n, cap), cap)
        self._finish(post, buf)

    def _decode_blosc(self, i: int, buf: np.ndarray, raw: bytes) -> None:
        """A Blosc frame: its LZ4 blocks through liblz4, or the whole frame through numcodecs."""
        if chunk_codecs.LZ4 is not None:
            one = blosc_single(raw, len(raw) - 4, self._nbytes)
            if one is not None:  # the frame of one LZ4 block our writer makes of one-byte values
                self._check(i, chunk_codecs.LZ4(ctypes_addr(raw) + 24, buf.ctypes.data, one, self._nbytes))
                return
        plan = self._rows(i, buf, raw) if chunk_codecs.LZ4 is not None else None
        if plan is not None:
            self._decode_rows(i, buf, raw, *plan)
            return
        declared = int.from_bytes(raw[4:8], "little") if len(raw) >= 20 else -1  # the header's nbytes
        if declared != self._nbytes:  # c-blosc would decode a short frame into `buf` without a word
            raise DatasetError(f"{self.file}: chunk {i} decompresses to {declared} bytes, "
                               f"expected {self._nbytes}")
        try:
            self._fallback.decode(memoryview(raw)[:-4], out=buf)
        except Exception as e:  # a Blosc error on data whose crc passed: a broken writer
            raise DatasetError(f"{self.file}: chunk {i} does not decompress ({e})") from None

    def _decode(self, i: int, buf: np.ndarray, raw: bytes | None = None) -> None:
        """Read (unless given ``raw``), check and decompress chunk ``i`` into ``buf``."""
        if raw is None:
            raw = self._raw(i)
            if raw is None:
                buf.fill(self.fill)
                return
        if self.codec == "blosc":
            self._decode_blosc(i, buf, raw)
            return
        if self.codec == "lz4":
            self._decode_lz4(i, buf, raw)
            return
        if chunk_codecs.ZSTD is not None:
            # raw minus its crc tail, no copy
            r = chunk_codecs.ZSTD[0](buf.ctypes.data, self._nbytes, raw, len(raw) - 4)
            self._check(i, r)
            return
        body = memoryview(raw)[:-4]
        declared = zstd_content_size(body)
        if declared is not None and declared != self._nbytes:  # decoding into `buf` would hide it
            raise DatasetError(f"{self.file}: chunk {i} decompresses to {declared} bytes, "
                               f"expected {self._nbytes}")
        try:
            self._fallback.decode(body, out=buf)
        except Exception as e:  # a zstd error on data whose crc passed: a broken writer
            raise DatasetError(f"{self.file}: chunk {i} does not decompress ({e})") from None

    def _decode_lz4(self, i: int, buf: np.ndarray, raw: bytes) -> None:
        """Decompress ``raw`` (header already checked by ``_raw``) into ``buf``."""
        if chunk_codecs.LZ4 is not None:
            r = chunk_codecs.LZ4(ctypes_addr(raw) + 4, buf.ctypes.data, len(raw) - 8, self._nbytes)
            self._check(i, r)
            return
        try:
            self._fallback.decode(memoryview(raw)[:-4], out=buf)
        except Exception as e:  # an lz4 error on data whose crc passed: a broken writer
            raise DatasetError(f"{self.file}: chunk {i} does not decompress ({e})") from None

    def _chunk(self, i: int) -> np.ndarray:
        c = self._cache.get(i)
        if c is not None:
            self._cache.move_to_end(i)
            return c
        p = self._pending.pop(i, None)
        done = False
        if p is not None:
            buf = p.buf
            try:
                done = p.finish()  # the decode thread's outcome; raises its error here, in the reader
            except BaseException:
                self._free.append(buf)
                raise
        if not done:  # not pending, or its task never ran (pool shut down): decode it here
            if self._index is None:
                self._open()
            buf = self._buffer() if p is None else buf
            try:
                self._decode(i, buf)
            except BaseException:
                self._free.append(buf)
                raise
        self._evict(1)
        self._cache[i] = buf
        return buf

    def plan_ahead(self, lo: int, hi: int, limit: int = 64) -> list[Pending]:
        """A ``Pending`` (read and crc-checked here, decompressed on another thread once sent
        with ``Pending.submit_groups``) for each stored chunk of frames ``[lo, hi)`` not cached or
        pending yet, filed as pending, each with a buffer of its own. A hint: trouble opening the
        shard is left for the read to raise; a chunk's read or crc error is kept and raised by the
        read that reaches it."""
        if self._index is None:
            try:
                self._open()
            except Exception:
                return []
        items = []
        for i in range(lo // self.chunk, -(-hi // self.chunk) if hi > lo else 0):
            if len(self._pending) >= limit:
                break
            if i in self._cache or i in self._pending or self._index[i, 0] == EMPTY:
                continue
            buf = self._buffer()
            try:
                it = Pending(self, i, buf, self._raw(i))
                if self._lib() is not None:  # else (or for a frame only numcodecs reads) in Python
                    it.rows, it.post = self._rows(i, buf, it.raw) or (None, None)
            except DatasetError as e:
                it = Pending(self, i, buf, None, e)
            self._pending[i] = it
            items.append(it)
        return items

    def __getitem__(self, sl: slice) -> np.ndarray:
        lo, hi, _ = sl.indices(self.shape[0])
        if hi <= lo:
            return np.zeros((0, *self.shape[1:]), self.dtype)
        out = np.empty((hi - lo, *self.shape[1:]), self.dtype)
        self.read_into(lo, hi, out)
        return out

    def read_into(self, lo: int, hi: int, out: np.ndarray) -> None:
        """Copy frames ``[lo, hi)`` into ``out`` (``[hi - lo, *shape[1:]]``, e.g. a view of a batch)."""
        if not 0 <= lo <= hi <= self.shape[0]:
            raise IndexError(f"{self.path}: frames [{lo}, {hi}) outside [0, {self.shape[0]})")
        c = self.chunk
        pos = lo
        while pos < hi:
            i = pos // c
            base = i * c
            b = min(hi, base + c)
            out[pos - lo:b - lo] = self._chunk(i)[pos - base:b - base]
            pos = b

    def close(self) -> None:
        if self._fd is not None:
            if os is not None:  # None at interpreter shutdown
                os.close(self._fd)
            self._fd = None

    def __del__(self):
        self.close()



def open_fast(path: Path, cache_bytes: int = 32 << 20,
              max_chunks: int | None = None) -> FastShardArray | None:
    """The fast reader for the array at ``path``, or None when its layout is not ours."""
    try:
        meta = json.loads((path / "zarr.json").read_text())
    except FileNotFoundError:
        raise DatasetError(f"{path / 'zarr.json'}: missing") from None
    except (OSError, json.JSONDecodeError) as e:
        raise DatasetError(f"{path / 'zarr.json'}: unreadable ({e})") from None
    layout = _expected_codecs(meta)
    if layout is None:
        return None
    return FastShardArray(path, meta, layout[0], cache_bytes, max_chunks, layout[1])

