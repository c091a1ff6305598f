"""A fast reader for the Zarr v3 arrays our writer makes (one shard, bytes -> zstd -> crc32c).

zarr-python costs ~2 ms per read in its async machinery, which dominates random [T]-step windows.
Our arrays are always one shard with a fixed codec chain, so reading a chunk is: look it up in the
shard index (read once, crc32c-checked), check the chunk's crc32c, zstd-decompress. Arrays with
any other layout are read with zarr-python instead (`open_fast` returns None for them).
Spec: Zarr v3 core + the sharding_indexed and crc32c codec specifications.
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


def _expected_codecs(meta: dict) -> tuple[list[int], int] | None:
    """(inner chunk shape, zstd level) when the array has exactly our layout, else None."""
    try:
        (shard,) = meta["codecs"]
        cfg = shard["configuration"]
        inner = [c["name"] for c in cfg["codecs"]]
        index = [c["name"] for c in cfg["index_codecs"]]
        little = all(c.get("configuration", {}).get("endian", "little") == "little"
                     for c in cfg["codecs"] + cfg["index_codecs"] if c["name"] == "bytes")
        grid = meta["chunk_grid"]["configuration"]["chunk_shape"]
        if (shard["name"] == "sharding_indexed" and inner == ["bytes", "zstd", "crc32c"]
                and index == ["bytes", "crc32c"] and cfg.get("index_location", "end") == "end" and little
                and meta["chunk_key_encoding"]["name"] == "default"
                and meta["chunk_key_encoding"].get("configuration", {}).get("separator", "/") == "/"
                and grid[0] >= meta["shape"][0] and list(grid[1:]) == list(meta["shape"][1:])):
            return list(cfg["chunk_shape"]), 0
    except (KeyError, TypeError, ValueError):
        pass
    return None


class FastShardArray:
    """Read-only slices along the first axis of a one-shard array, with a decoded-chunk cache.

    Chunks are decoded into reused buffers (evicted ones): fresh ~100 KiB buffers cost more in
    page faults than the zstd decode itself. (Decoding ahead on a thread does not pay: the decode
    thread waits for the GIL between chunks while the reading thread holds it.)
    """

    def __init__(self, path: Path, meta: dict, chunk_shape: list[int], cache_bytes: int = 32 << 20,
                 max_chunks: int | None = None):
        import google_crc32c
        from numcodecs import Zstd

        self.path = path
        self.shape = tuple(meta["shape"])
        self.dtype = np.dtype(meta["data_type"])
        self.chunk = int(chunk_shape[0])
        self.chunk_shape = tuple(chunk_shape)
        self.fill = meta.get("fill_value", 0)
        self.file = path / "c" / "/".join("0" * len(self.shape))
        self._crc = google_crc32c.value
        self._zstd = Zstd()
        self._fd = None
        self._index = None
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._free: list[np.ndarray] = []  # evicted buffers, decoded into next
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

    def _decode(self, i: int, buf: np.ndarray) -> None:
        """Read, check and decompress chunk ``i`` into ``buf``."""
        off, n = self._index[i]
        if off == _EMPTY:
            buf.fill(self.fill)
            return
        off, n = int(off), int(n)
        if off + n > self._size or n < 4:
            raise DatasetError(f"{self.file}: chunk {i} lies outside the file (truncated)")
        raw = os.pread(self._fd, n, off)
        if self._crc(raw[:-4]) != int.from_bytes(raw[-4:], "little"):
            raise DatasetError(f"{self.file}: chunk {i} fails its crc32c check (corrupt data)")
        if _ZSTD is not None:
            fn, is_error, error_name = _ZSTD
            r = fn(buf.ctypes.data, self._nbytes, raw, len(raw) - 4)  # raw minus its crc tail, no copy
            if is_error(r):
                raise DatasetError(f"{self.file}: chunk {i} does not decompress "
                                   f"({error_name(r).decode(errors='replace')})")
            if r != self._nbytes:
                raise DatasetError(f"{self.file}: chunk {i} decompresses to {r} bytes, expected {self._nbytes}")
            return
        body = memoryview(raw)[:-4]
        declared = zstd_content_size(body)
        if declared is not None and declared != self._nbytes:  # decoding into `buf` would hide it
            raise DatasetError(f"{self.file}: chunk {i} decompresses to {declared} bytes, expected {self._nbytes}")
        try:
            self._zstd.decode(body, out=buf)
        except Exception as e:  # a zstd error on data whose crc passed: a broken writer
            raise DatasetError(f"{self.file}: chunk {i} does not decompress ({e})") from None

    def _chunk(self, i: int) -> np.ndarray:
        c = self._cache.get(i)
        if c is not None:
            self._cache.move_to_end(i)
            return c
        if self._index is None:
            self._open()
        buf = self._buffer()
        try:
            self._decode(i, buf)
        except BaseException:
            self._free.append(buf)
            raise
        self._evict(1)
        self._cache[i] = buf
        return buf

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
    return FastShardArray(path, meta, layout[0], cache_bytes, max_chunks)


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
                attributes: dict | None = None) -> None:
    """Write ``data`` [n, ...] as a one-shard Zarr v3 array at ``path`` (bytes -> zstd -> crc32c)."""
    import google_crc32c
    from numcodecs import Zstd

    n = data.shape[0]
    c = max(1, min(chunk_frames, n))
    n_chunks = -(-n // c)
    dtype = data.dtype
    le = dtype.newbyteorder("<")
    data = np.ascontiguousarray(data, dtype=le)
    zstd = Zstd(level=level)
    blobs, index = [], np.empty((n_chunks, 2), "<u8")
    offset = 0
    for i in range(n_chunks):
        block = data[i * c:(i + 1) * c]
        if block.shape[0] < c:  # a regular grid stores edge chunks whole, padded with the fill value
            pad = np.full((c - block.shape[0], *data.shape[1:]), _fill_value(dtype), le)
            block = np.concatenate([block, pad])
        raw = zstd.encode(block)  # numcodecs reads the contiguous buffer directly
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
            "codecs": [_bytes_codec(dtype), {"name": "zstd", "configuration": {"level": level, "checksum": False}},
                       {"name": "crc32c"}],
            "index_codecs": [{"name": "bytes", "configuration": {"endian": "little"}}, {"name": "crc32c"}],
            "index_location": "end"}}],
        "attributes": attributes or {}, "zarr_format": 3, "node_type": "array", "storage_transformers": [],
    }
    (path / "zarr.json").write_text(json.dumps(meta))
