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
    """Read-only slices along the first axis of a one-shard array, with a decoded-chunk cache."""

    def __init__(self, path: Path, meta: dict, chunk_shape: list[int], cache_bytes: int = 32 << 20):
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
        self._cache_bytes = cache_bytes
        self._cached = 0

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

    def _chunk(self, i: int) -> np.ndarray:
        c = self._cache.get(i)
        if c is not None:
            self._cache.move_to_end(i)
            return c
        if self._index is None:
            self._open()
        off, n = self._index[i]
        if off == _EMPTY:
            c = np.full(self.chunk_shape, self.fill, self.dtype)
        else:
            off, n = int(off), int(n)
            if off + n > self._size or n < 4:
                raise DatasetError(f"{self.file}: chunk {i} lies outside the file (truncated)")
            raw = os.pread(self._fd, n, off)
            if self._crc(raw[:-4]) != int.from_bytes(raw[-4:], "little"):
                raise DatasetError(f"{self.file}: chunk {i} fails its crc32c check (corrupt data)")
            try:
                data = self._zstd.decode(raw[:-4])
            except Exception as e:  # a zstd error on data whose crc passed: a broken writer
                raise DatasetError(f"{self.file}: chunk {i} does not decompress ({e})") from None
            c = np.frombuffer(data, self.dtype).reshape(self.chunk_shape)
        self._cache[i] = c
        self._cached += c.nbytes
        while self._cached > self._cache_bytes and len(self._cache) > 1:
            _, old = self._cache.popitem(last=False)
            self._cached -= old.nbytes
        return c

    def __getitem__(self, sl: slice) -> np.ndarray:
        lo, hi, _ = sl.indices(self.shape[0])
        if hi <= lo:
            return np.zeros((0, *self.shape[1:]), self.dtype)
        first, last = lo // self.chunk, (hi - 1) // self.chunk
        if first == last:
            base = first * self.chunk
            return self._chunk(first)[lo - base:hi - base].copy()
        out = np.empty((hi - lo, *self.shape[1:]), self.dtype)
        pos = lo
        for i in range(first, last + 1):
            base = i * self.chunk
            a, b = pos - base, min(hi, base + self.chunk) - base
            out[pos - lo:pos - lo + b - a] = self._chunk(i)[a:b]
            pos = base + b
        return out

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __del__(self):
        self.close()


def open_fast(path: Path, cache_bytes: int = 32 << 20) -> FastShardArray | None:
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
    return FastShardArray(path, meta, layout[0], cache_bytes)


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
