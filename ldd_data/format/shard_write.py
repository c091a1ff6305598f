"""Writing one shard: its step and episode tables (Parquet), its dense arrays (Zarr), its
statistics and the checksums of every file, staged and then renamed into place whole.

Split from the writer: a shard is written from the writer's buffer but needs nothing else of it,
and ``merge`` writes the tables of absorbed shards the same way (``parquet_bytes``).
"""
from __future__ import annotations

import io
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from . import statistics as st
from .files import atomic_write_json, fsync_dir, sha256_file, write_bytes_durable
from .manifest import SHARDS, shard_dir_name
from .recovery import STAGING
from .schema import EPISODE_LANGUAGE, FieldSpec, episode_schema
from .zarr_write import write_array, write_group

CHUNK_BYTES = 128 * 1024  # uncompressed bytes per Zarr chunk: a few windows per read


def chunk_frames(spec: FieldSpec) -> int:
    """Frames per Zarr chunk of a dense field: about ``CHUNK_BYTES`` uncompressed."""
    frame = int(np.prod(spec.shape)) * spec.np_dtype.itemsize
    return max(1, min(1 << 16, CHUNK_BYTES // max(frame, 1)))


def write_shard(root: Path, sid: int, start: int, batches: list[dict[str, Any]], rows: list[dict[str, Any]],
                fields: list[FieldSpec], schema: pa.Schema, codec: str, level: int) -> dict[str, Any]:
    """Write shard ``sid`` (its first step is global step ``start``) from step ``batches`` and
    episode ``rows``: staged, checksummed, then renamed into ``shards/`` in one step. Returns
    the record the next commit lists it from (id, start, steps, episodes, files, stats, rows)."""
    columns = [f for f in fields if not f.dense]
    dense = [f for f in fields if f.dense]
    name = shard_dir_name(sid)
    staging = root / STAGING / name
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    n = sum(b["_n"] for b in batches)
    stats = st.empty_dataset_stats(fields)

    cols: dict[str, Any] = {}
    for fld in schema:
        parts = [b[fld.name] for b in batches]
        if parts and isinstance(parts[0], np.ndarray):
            cols[fld.name] = pa.array(np.concatenate(parts), fld.type)
        else:
            cols[fld.name] = pa.concat_arrays(parts) if parts else pa.array([], fld.type)
    steps_table = pa.Table.from_pydict(cols, schema=schema)
    for f in columns:
        st.update_field_stats(stats["steps"][f.name], f, steps_table[f.name].combine_chunks())
    files = {"steps.parquet": parquet_bytes(steps_table, level)}

    ep_table = pa.Table.from_pylist(rows, schema=episode_schema())
    for k in EPISODE_LANGUAGE:
        st.update_field_stats(stats["episodes"][k], None, ep_table[k].combine_chunks())
    files["episodes.parquet"] = parquet_bytes(ep_table, level)
    for rel, data in files.items():
        write_bytes_durable(staging / rel, data)

    if dense and n:
        # no global offsets inside a shard's files but the tables': shards stay relocatable (absorb)
        write_group(staging / "arrays.zarr", {"steps": n})
        for f in dense:
            data = (np.concatenate([b[f.name] for b in batches]) if len(batches) > 1
                    else batches[0][f.name])
            st.update_field_stats(stats["steps"][f.name], f, data)
            write_array(staging / "arrays.zarr" / f.name, data, chunk_frames(f), level,
                        {"kind": f.kind}, codec=codec)
    atomic_write_json(staging / "stats.json", stats, compact=True)

    # Checksums of every file, then move the finished shard into place in one rename.
    checks = {}
    for p in sorted(staging.rglob("*")):
        if p.is_file():
            rel = p.relative_to(staging).as_posix()
            checks[f"{SHARDS}/{name}/{rel}"] = {"sha256": sha256_file(p), "bytes": p.stat().st_size}
    (root / SHARDS).mkdir(exist_ok=True)
    os.replace(staging, root / SHARDS / name)
    fsync_dir(root / SHARDS)
    return {"id": sid, "start": start, "steps": n, "episodes": len(rows),
            "files": checks, "stats": stats, "rows": rows}


def parquet_bytes(table: pa.Table, level: int) -> bytes:
    """``table`` as a shard's Parquet file (zstd at ``level``, page checksums)."""
    sink = io.BytesIO()
    pq.write_table(table, sink, compression="zstd", compression_level=level,
                   write_page_checksum=True, row_group_size=16384)
    return sink.getvalue()
