"""The writer of our Zarr v3 arrays: one shard, bytes -> blosc (lz4), zstd or the legacy lz4 ->
crc32c, as ``zarr_read`` reads them fast (and zarr-python and TensorStore read them too; tests check).

zarr-python spends ~7x the compression time in its async pipeline when writing a shard; our
arrays are simple enough to encode directly. Split from the reader: writing needs none of the
reader's caches or threads.
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import google_crc32c
import numpy as np
from numcodecs import LZ4, Blosc, Zstd

from .chunk_codecs import BLOSC_CLEVEL, BLOSC_SHUFFLE, CODECS, DEFAULT_CODEC, inner_codec
from .files import checksum

def _fill_value(dtype: np.dtype):
    return False if dtype == np.bool_ else 0.0 if dtype.kind == "f" else 0


def _bytes_codec(dtype: np.dtype) -> dict:
    if dtype.itemsize == 1:
        return {"name": "bytes"}
    return {"name": "bytes", "configuration": {"endian": "little"}}


def write_group(path: Path, attributes: dict) -> dict[str, dict]:
    """A Zarr v3 group at ``path``; returns the checksum of its ``zarr.json`` as ``write_array`` does."""
    path.mkdir(parents=True, exist_ok=True)
    text = json.dumps({"attributes": attributes, "zarr_format": 3, "node_type": "group"}).encode()
    (path / "zarr.json").write_bytes(text)
    return {"zarr.json": checksum(text)}


def frame_blocks(parts: list[np.ndarray], c: int):
    """Blocks of ``c`` frames over the concatenation of ``parts`` (all of one dtype and frame shape),
    without concatenating them: a block inside one part is a view of it, one across parts is joined,
    and the last block is padded with the fill value (a regular grid stores edge chunks whole)."""
    held: list[np.ndarray] = []
    have = 0
    for p in parts:
        i = 0
        if held:  # a block begun in the part before
            i = min(c - have, len(p))
            held.append(p[:i])
            have += i
            if have < c:
                continue
            yield np.concatenate(held)
            held, have = [], 0
        while len(p) - i >= c:
            yield p[i:i + c]
            i += c
        if i < len(p):
            held, have = [p[i:]], len(p) - i
    if held:
        p = held[0]
        held.append(np.full((c - have, *p.shape[1:]), _fill_value(p.dtype), p.dtype))
        yield np.concatenate(held)


def write_array(path: Path, data: np.ndarray | list[np.ndarray], chunk_frames: int, level: int = 3,
                attributes: dict | None = None, codec: str = DEFAULT_CODEC) -> dict[str, dict]:
    """Write ``data`` [n, ...] as a one-shard Zarr v3 array at ``path`` (bytes -> ``codec`` -> crc32c;
    ``level`` is zstd's, unused by the others). ``data`` may be a list of arrays [n_i, ...], written as
    their concatenation (without making it). The shard file is fsynced (its metadata file is not: it
    is written again by nothing, and small). Returns the checksums of the files written,
    {path relative to ``path``: {"sha256", "bytes"}}, computed from the bytes written."""
    if codec not in CODECS:
        raise ValueError(f"codec {codec!r}: not one of {', '.join(CODECS)}")
    parts = list(data) if isinstance(data, (list, tuple)) else [data]
    dtype = parts[0].dtype
    le = dtype.newbyteorder("<")
    parts = [np.ascontiguousarray(p, dtype=le) for p in parts]
    n = sum(p.shape[0] for p in parts)
    frame_shape = list(parts[0].shape[1:])
    c = max(1, min(chunk_frames, n))
    n_chunks = -(-n // c)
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
    for i, block in enumerate(frame_blocks(parts, c) if n else ()):
        raw = compressor.encode(block)  # numcodecs reads the contiguous buffer directly
        blobs.append(raw)
        blobs.append(google_crc32c.value(raw).to_bytes(4, "little"))
        index[i] = (offset, len(raw) + 4)
        offset += len(raw) + 4
    idx = index.tobytes()
    blobs.append(idx)
    blobs.append(google_crc32c.value(idx).to_bytes(4, "little"))
    rel = "c/" + "/".join("0" * (1 + len(frame_shape)))
    shard = path / rel
    shard.parent.mkdir(parents=True, exist_ok=True)
    digest = hashlib.sha256()
    with open(shard, "wb") as f:
        for b in blobs:
            f.write(b)
            digest.update(b)
        f.flush()
        os.fsync(f.fileno())
    shape = [n, *frame_shape]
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
    text = json.dumps(meta).encode()
    (path / "zarr.json").write_bytes(text)
    return {rel: {"sha256": digest.hexdigest(), "bytes": offset + len(idx) + 4},
            "zarr.json": checksum(text)}
