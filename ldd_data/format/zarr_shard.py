"""A fast reader for the Zarr v3 arrays our writer makes (one shard, bytes -> lz4 or zstd -> crc32c).

zarr-python costs ~2 ms per read in its async machinery, which dominates random [T]-step windows.
Our arrays are always one shard with a fixed codec chain, so reading a chunk is: look it up in the
shard index (read once, crc32c-checked), check the chunk's crc32c, decompress. Arrays with any
other layout are read with zarr-python instead (`open_fast` returns None for them).
Spec: Zarr v3 core + the sharding_indexed and crc32c codec specifications. The inner compressor is
the core "zstd" codec or "numcodecs.lz4" (zarr-python's name for numcodecs' LZ4: a 4-byte
little-endian decompressed size, then one LZ4 block), chosen per array when it is written.
"""
from __future__ import annotations

import json
import os
from collections import OrderedDict
from pathlib import Path

import numpy as np

from .files import DatasetError

_EMPTY = np.uint64(2**64 - 1)


def _libzstd():
    """libzstd's one-shot ZSTD_decompress through ctypes, or None: per 100 KiB chunk it is ~30%
    faster than numcodecs' wrapper (no buffer-protocol checks in Python), and it reports the
    decompressed size, so a short chunk cannot pass unnoticed."""
    import ctypes
    import ctypes.util
    name = ctypes.util.find_library("zstd")
    if name is None:
        return None
    try:
        lib = ctypes.CDLL(name)
        fn, is_error, error_name = lib.ZSTD_decompress, lib.ZSTD_isError, lib.ZSTD_getErrorName
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_char_p, ctypes.c_size_t]
    fn.restype = ctypes.c_size_t
    is_error.argtypes, is_error.restype = [ctypes.c_size_t], ctypes.c_uint
    error_name.argtypes, error_name.restype = [ctypes.c_size_t], ctypes.c_char_p
    return fn, is_error, error_name


try:
    _ZSTD = _libzstd()
except Exception:  # any trouble loading it: numcodecs instead
    _ZSTD = None


def _liblz4():
    """liblz4's LZ4_decompress_safe through ctypes, or None (numcodecs.LZ4 then): it returns the
    decompressed size (negative for a malformed block) and never writes past its capacity."""
    import ctypes
    import ctypes.util
    name = ctypes.util.find_library("lz4")
    if name is None:
        return None
    try:
        fn = ctypes.CDLL(name).LZ4_decompress_safe
    except (OSError, AttributeError):
        return None
    # src, dst as addresses: the source starts 4 bytes into the stored chunk (after numcodecs' header)
    fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int, ctypes.c_int]
    fn.restype = ctypes.c_int
    return fn


try:
    _LZ4 = _liblz4()
except Exception:  # any trouble loading it: numcodecs instead
    _LZ4 = None

CODECS = ("lz4", "zstd")
# the inner-chunk codec entry each of our codecs is recorded as (zarr-python reads both)
_INNER_NAME = {"zstd": "zstd", "lz4": "numcodecs.lz4"}


def zstd_content_size(frame: bytes | memoryview) -> int | None:
    """The decompressed size a zstd frame header declares (RFC 8878 3.1.1.1), None if it has none."""
    if len(frame) < 6 or bytes(frame[:4]) != b"\x28\xb5\x2f\xfd":
        return None
    fhd = frame[4]
    fcs_flag, single = fhd >> 6, (fhd >> 5) & 1
    pos = 5 + (0 if single else 1) + (0, 1, 2, 4)[fhd & 3]
    size = (1 if single else 0, 2, 4, 8)[fcs_flag]
    if size == 0 or len(frame) < pos + size:
        return None
    v = int.from_bytes(frame[pos:pos + size], "little")
    return v + 256 if size == 2 else v


def _expected_codecs(meta: dict) -> tuple[list[int], str] | None:
    """(inner chunk shape, "lz4" or "zstd") when the array has exactly our layout, else None."""
    try:
        (shard,) = meta["codecs"]
        cfg = shard["configuration"]
        inner = [c["name"] for c in cfg["codecs"]]
        index = [c["name"] for c in cfg["index_codecs"]]
        little = all(c.get("configuration", {}).get("endian", "little") == "little"
                     for c in cfg["codecs"] + cfg["index_codecs"] if c["name"] == "bytes")
        grid = meta["chunk_grid"]["configuration"]["chunk_shape"]
        codec = {v: k for k, v in _INNER_NAME.items()}.get(inner[1]) if len(inner) == 3 else None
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
        import google_crc32c
        from numcodecs import LZ4, Zstd

        self.path = path
        self.shape = tuple(meta["shape"])
        self.dtype = np.dtype(meta["data_type"])
        self.chunk = int(chunk_shape[0])
        self.chunk_shape = tuple(chunk_shape)
        self.fill = meta.get("fill_value", 0)
        self.file = path / "c" / "/".join("0" * len(self.shape))
        self._crc = google_crc32c.value
        self.codec = codec
        self._zstd = Zstd() if codec == "zstd" else LZ4()  # the fallback decoder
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
        if off == _EMPTY:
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
                raise DatasetError(f"{self.file}: chunk {i} decompresses to {declared} bytes, expected {self._nbytes}")
        return raw

    def _check(self, i: int, r: int) -> None:
        """Raise for what libzstd's ZSTD_decompress (or liblz4's LZ4_decompress_safe) returned for
        chunk ``i``, unless it is a whole chunk."""
        if self.codec == "lz4":
            if r < 0 or r >= 1 << 63:  # negative; from a kernel, as the int64 it was stored as
                raise DatasetError(f"{self.file}: chunk {i} does not decompress (malformed LZ4 block)")
        else:
            _, is_error, error_name = _ZSTD
            if is_error(r):
                raise DatasetError(f"{self.file}: chunk {i} does not decompress "
                                   f"({error_name(r).decode(errors='replace')})")
        if r != self._nbytes:
            raise DatasetError(f"{self.file}: chunk {i} decompresses to {r} bytes, expected {self._nbytes}")

    def _decode(self, i: int, buf: np.ndarray, raw: bytes | None = None) -> None:
        """Read (unless given ``raw``), check and decompress chunk ``i`` into ``buf``."""
        if raw is None:
            raw = self._raw(i)
            if raw is None:
                buf.fill(self.fill)
                return
        if self.codec == "lz4":
            self._decode_lz4(i, buf, raw)
            return
        if _ZSTD is not None:
            r = _ZSTD[0](buf.ctypes.data, self._nbytes, raw, len(raw) - 4)  # raw minus its crc tail, no copy
            self._check(i, r)
            return
        body = memoryview(raw)[:-4]
        declared = zstd_content_size(body)
        if declared is not None and declared != self._nbytes:  # decoding into `buf` would hide it
            raise DatasetError(f"{self.file}: chunk {i} decompresses to {declared} bytes, expected {self._nbytes}")
        try:
            self._zstd.decode(body, out=buf)
        except Exception as e:  # a zstd error on data whose crc passed: a broken writer
            raise DatasetError(f"{self.file}: chunk {i} does not decompress ({e})") from None

    def _decode_lz4(self, i: int, buf: np.ndarray, raw: bytes) -> None:
        """Decompress ``raw`` (header already checked by ``_raw``) into ``buf``."""
        if _LZ4 is not None:
            self._check(i, _LZ4(ctypes_addr(raw) + 4, buf.ctypes.data, len(raw) - 8, self._nbytes))
            return
        try:
            self._zstd.decode(memoryview(raw)[:-4], out=buf)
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

    def plan_ahead(self, lo: int, hi: int, limit: int = 64) -> list["Pending"]:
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
            if i in self._cache or i in self._pending or self._index[i, 0] == _EMPTY:
                continue
            try:
                it = Pending(self, i, self._buffer(), self._raw(i))
            except DatasetError as e:
                it = Pending(self, i, self._buffer(), None, e)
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


_many: dict[str, object] = {}


def _decode_many(codec: str):
    """A Numba kernel (nogil) calling ZSTD_decompress or LZ4_decompress_safe for a run of chunks,
    or None (no Numba or no library): a decode thread then needs the GIL once per run, not three
    times per chunk, which otherwise costs more in hand-offs between threads than the decode it moves."""
    if (_ZSTD if codec == "zstd" else _LZ4) is None:  # checked per call: tests switch decoders
        return None
    if codec not in _many:
        _many[codec] = False
        try:
            import ctypes
            from .._jit import HAVE_NUMBA
            fn = _ZSTD[0] if codec == "zstd" and _ZSTD is not None else _LZ4 if codec == "lz4" else None
            if fn is None or not HAVE_NUMBA:
                return None
            import numba
            u = ctypes.c_size_t  # pointers as integers: the same ABI, and what Numba passes freely
            addr = ctypes.cast(fn, ctypes.c_void_p).value
            if codec == "zstd":
                zd = ctypes.CFUNCTYPE(u, u, u, u, u)(addr)

                @numba.njit(nogil=True)
                def many(args, res):  # args rows: dst, capacity, src, src length
                    for j in range(args.shape[0]):
                        res[j] = zd(args[j, 0], args[j, 1], args[j, 2], args[j, 3])
            else:
                i32 = ctypes.c_int
                lz = ctypes.CFUNCTYPE(i32, u, u, i32, i32)(addr)

                @numba.njit(nogil=True)
                def many(args, res):  # the same rows; lz4 takes (src, dst, src length, capacity)
                    for j in range(args.shape[0]):
                        res[j] = lz(args[j, 2], args[j, 0], np.int32(args[j, 3]), np.int32(args[j, 1]))

            many(np.zeros((0, 4), np.uint64), np.zeros(0, np.uint64))  # compile now, on the caller's thread
            _many[codec] = many
        except Exception:  # any trouble: the plain Python decode
            _many[codec] = False
    return _many[codec] or None


class Pending:
    """A chunk being decoded ahead: its buffer, its stored bytes (or the error reading them), and
    once ``submit_groups`` has sent it to a decode thread, the future of its run of chunks."""
    __slots__ = ("array", "i", "buf", "raw", "error", "fut", "pos")

    def __init__(self, array: FastShardArray, i: int, buf: np.ndarray, raw: bytes | None,
                 error: BaseException | None = None):
        self.array, self.i, self.buf, self.raw, self.error = array, i, buf, raw, error
        self.fut, self.pos = None, 0

    @staticmethod
    def submit_groups(pool, items: list["Pending"], groups: int) -> None:
        """Split ``items`` into ``groups`` runs in reading order and decode each on ``pool``."""
        items = [it for it in items if it.error is None]
        if not items:
            return
        by_codec: dict[str, list[Pending]] = {}  # a dataset may mix codecs (absorbed shards)
        for it in items:
            by_codec.setdefault(it.array.codec, []).append(it)
        for codec, group in by_codec.items():
            Pending._submit(pool, group, groups, _decode_many(codec), 4 if codec == "lz4" else 0)

    @staticmethod
    def _submit(pool, items: list["Pending"], groups: int, many, skip: int) -> None:
        per = -(-len(items) // groups)
        for j in range(0, len(items), per):
            run = items[j:j + per]
            if many is not None:  # the source skips lz4's size header; the length, the crc tail too
                args = np.array([(it.buf.ctypes.data, it.array._nbytes,
                                  ctypes_addr(it.raw) + skip, len(it.raw) - 4 - skip) for it in run], np.uint64)
                res = np.zeros(len(run), np.uint64)
                fut = pool.submit(many, args, res)
                fut.codes = res
            else:
                fut = pool.submit(Pending._decode_run, run)
                fut.codes = None
            for pos, it in enumerate(run):
                it.fut, it.pos = fut, pos

    @staticmethod
    def _decode_run(run: list["Pending"]) -> list[BaseException | None]:
        errors: list[BaseException | None] = []
        for it in run:
            try:
                it.array._decode(it.i, it.buf, it.raw)
                errors.append(None)
            except BaseException as e:
                errors.append(e)
        return errors

    def finish(self) -> bool:
        """On the reading thread: True once the buffer holds the chunk; raises its error (with the
        file name); False when it was never decoded (its task did not run)."""
        if self.error is not None:
            raise self.error
        if self.fut is None:
            return False
        try:
            out = self.fut.result()
        except BaseException:  # cancelled: the pool was shut down
            return False
        if self.fut.codes is not None:
            r = int(self.fut.codes[self.pos])
            # lz4's int result was stored as uint64: back to its sign
            self.array._check(self.i, r - (1 << 64) if self.array.codec == "lz4" and r >= 1 << 63 else r)
        elif out[self.pos] is not None:
            raise out[self.pos]
        self.raw = None
        return True


def ctypes_addr(b: bytes) -> int:
    """The address of a bytes object's data (kept alive by its ``Pending``)."""
    import ctypes
    return ctypes.cast(ctypes.c_char_p(b), ctypes.c_void_p).value


def open_fast(path: Path, cache_bytes: int = 32 << 20, max_chunks: int | None = None) -> FastShardArray | None:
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


# ----------------------------------------------------------------------------------------- writing
# zarr-python spends ~7x the compression time in its async pipeline when writing a shard; our
# arrays are simple enough to encode directly. zarr-python reads what this writes (tests check).

def _fill_value(dtype: np.dtype):
    return False if dtype == np.bool_ else 0.0 if dtype.kind == "f" else 0


def _bytes_codec(dtype: np.dtype) -> dict:
    return {"name": "bytes"} if dtype.itemsize == 1 else {"name": "bytes", "configuration": {"endian": "little"}}


def write_group(path: Path, attributes: dict) -> None:
    path.mkdir(parents=True, exist_ok=True)
    (path / "zarr.json").write_text(json.dumps({"attributes": attributes, "zarr_format": 3, "node_type": "group"}))


def write_array(path: Path, data: np.ndarray, chunk_frames: int, level: int = 3,
                attributes: dict | None = None, codec: str = "lz4") -> None:
    """Write ``data`` [n, ...] as a one-shard Zarr v3 array at ``path`` (bytes -> ``codec`` -> crc32c;
    ``level`` is zstd's, unused by lz4)."""
    import google_crc32c
    from numcodecs import LZ4, Zstd

    if codec not in CODECS:
        raise ValueError(f"codec {codec!r}: not one of {', '.join(CODECS)}")

    n = data.shape[0]
    c = max(1, min(chunk_frames, n))
    n_chunks = -(-n // c)
    dtype = data.dtype
    le = dtype.newbyteorder("<")
    data = np.ascontiguousarray(data, dtype=le)
    # numcodecs' LZ4 writes the 4-byte size header zarr-python's numcodecs.lz4 expects
    compressor = Zstd(level=level) if codec == "zstd" else LZ4(acceleration=1)
    inner = ({"name": "zstd", "configuration": {"level": level, "checksum": False}} if codec == "zstd"
             else {"name": "numcodecs.lz4", "configuration": {"acceleration": 1}})
    blobs, index = [], np.empty((n_chunks, 2), "<u8")
    offset = 0
    for i in range(n_chunks):
        block = data[i * c:(i + 1) * c]
        if block.shape[0] < c:  # a regular grid stores edge chunks whole, padded with the fill value
            pad = np.full((c - block.shape[0], *data.shape[1:]), _fill_value(dtype), le)
            block = np.concatenate([block, pad])
        raw = compressor.encode(block)  # numcodecs reads the contiguous buffer directly
        blob = bytes(raw) + google_crc32c.value(raw).to_bytes(4, "little")
        blobs.append(blob)
        index[i] = (offset, len(blob))
        offset += len(blob)
    idx = index.tobytes()
    blobs.append(idx + google_crc32c.value(idx).to_bytes(4, "little"))
    shard = path / "c" / "/".join("0" * data.ndim)
    shard.parent.mkdir(parents=True, exist_ok=True)
    with open(shard, "wb") as f:
        for b in blobs:
            f.write(b)
        f.flush()
        os.fsync(f.fileno())
    shape = list(data.shape)
    meta = {
        "shape": shape, "data_type": str(dtype) if dtype != np.bool_ else "bool",
        "chunk_grid": {"name": "regular", "configuration": {"chunk_shape": [n_chunks * c, *shape[1:]]}},
        "chunk_key_encoding": {"name": "default", "configuration": {"separator": "/"}},
        "fill_value": _fill_value(dtype),
        "codecs": [{"name": "sharding_indexed", "configuration": {
            "chunk_shape": [c, *shape[1:]],
            "codecs": [_bytes_codec(dtype), inner, {"name": "crc32c"}],
            "index_codecs": [{"name": "bytes", "configuration": {"endian": "little"}}, {"name": "crc32c"}],
            "index_location": "end"}}],
        "attributes": attributes or {}, "zarr_format": 3, "node_type": "array", "storage_transformers": [],
    }
    (path / "zarr.json").write_text(json.dumps(meta))
