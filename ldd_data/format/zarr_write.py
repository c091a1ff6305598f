"""The writer of our Zarr v3 arrays: one shard, bytes -> blosc (lz4), zstd or the legacy lz4 ->
crc32c, as ``zarr_read`` reads them fast (and zarr-python and TensorStore read them too; tests check).

zarr-python spends ~7x the compression time in its async pipeline when writing a shard; our
arrays are simple enough to encode directly. Split from the reader: writing needs none of the
reader's caches or threads.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import google_crc32c
import numpy as np
from numcodecs import LZ4, Blosc, Zstd

from .chunk_codecs import BLOSC_CLEVEL, BLOSC_SHUFFLE, CODECS, DEFAULT_CODEC, inner_codec

def _fill_value(dtype: np.dtype):
    return False if dtype == np.bool_ else 0.0 if dtype.kind == "f" else 0


def _bytes_codec(dtype: np.dtype) -> dict:
    if dtype.itemsize == 1:
        return {"name": "bytes"}
    return {"name": "bytes", "configuration": {"endian": "little"}}


def write_group(path: Path, attributes: dict) -> None:
    path.mkdir(parents=True, exist_ok=True)
    meta = {"attributes": attributes, "zarr_format": 3, "node_type": "group"}
    (path / "zarr.json").write_text(json.dumps(meta))


def write_array(path: Path, data: np.ndarray, chunk_frames: int, level: int = 3,
                attributes: dict | None = None, codec: str = DEFAULT_CODEC) -> None:
    """Write ``data`` [n, ...] as a one-shard Zarr v3 array at ``path`` (bytes -> ``codec`` -> crc32c;
    ``level`` is zstd's, unused by the others)."""
    if codec not in CODECS:
        raise ValueError(f"codec {codec!r}: not one of {', '.join(CODECS)}")

    n = data.shape[0]
    c = max(1, min(chunk_frames, n))
    n_chunks = -(-n // c)
    dtype = data.dtype
    le = dtype.newbyteorder("<")
    data = np.ascontiguousarray(data, dtype=le)
    inner = inner_codec(codec, le, level)
    if codec == "blosc":  # numcodecs' Blosc (c-blosc 1.x) takes the type size from the block's dtype
        shuffle = BLOSC_SHUFFLE[inner["configuration"]["shuffle"]]
        compressor = Blosc(cname="lz4", clevel=BLOSC_CLEVEL, shuffle=shuffle, blocksize=0)
    elif codec == "zstd":
        compressor = Zstd(level=level)
    else:  # numcodecs' LZ4 writes the 4-byte size header zarr-python's numcodecs.lz4 expects
        compressor = LZ4(acceleration=1)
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
