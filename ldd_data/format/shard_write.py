"""Writing one shard: its step and episode tables (Parquet), its dense arrays (Zarr), its
statistics and the checksums of every file, staged and then renamed into place whole.

Split from the writer: a shard is written from the writer's buffer but needs nothing else of it,
and ``merge`` writes the tables of absorbed shards the same way (``parquet_bytes``).

Speed: what runs mostly without the GIL (compressing and counting each dense array, Parquet's
encoding, tokenising text for its statistics, writing and fsyncing the files) runs in a few
threads while this one builds the tables; dense arrays are written from the writer's batches as
they are, never joined into one copy first. The files are the same byte for byte either way.
"""
from __future__ import annotations

import io
import os
import shutil
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from . import statistics as st
from .files import checksum, compact_json, write_bytes_durable
from .manifest import SHARDS, shard_dir_name
from .recovery import STAGING
from .schema import EPISODE_LANGUAGE, FieldSpec, episode_schema
from .zarr_write import write_array, write_group

CHUNK_BYTES = 128 * 1024  # uncompressed bytes per Zarr chunk: a few windows per read
THREADS = 3  # the two screen grids and the step table each have one
_pool: list = [None, None]  # [pid, executor]: a forked worker makes its own


def chunk_frames(spec: FieldSpec) -> int:
    """Frames per Zarr chunk of a dense field: about ``CHUNK_BYTES`` uncompressed."""
    frame = int(np.prod(spec.shape)) * spec.np_dtype.itemsize
    return max(1, min(1 << 16, CHUNK_BYTES // max(frame, 1)))


def _submit(threads: bool, fn, *args) -> Future:
    """``fn(*args)`` in the pool's threads (here and now without ``threads``)."""
    if not threads:
        done: Future = Future()
        try:
            done.set_result(fn(*args))
        except Exception as e:  # noqa: BLE001 - raised by result(), as from a thread
            done.set_exception(e)
        return done
    if _pool[1] is None or _pool[0] != os.getpid():
        _pool[:] = [os.getpid(), ThreadPoolExecutor(THREADS, thread_name_prefix="ldd-shard")]
    return _pool[1].submit(fn, *args)


def _write_file(path: Path, data: bytes) -> dict[str, Any]:
    """Write ``data`` to ``path`` durably; its checksum entry, from the bytes written."""
    write_bytes_durable(path, data)
    return checksum(data)


def _dense(arrays: Path, spec: FieldSpec, parts: list[np.ndarray], codec: str, level: int) -> tuple:
    """One dense field's statistics and array (a thread's job): (stats, checksums by path)."""
    d = st.new_field_stats(spec)
    st.update_dense_stats(d, spec, parts)
    files = write_array(arrays / spec.name, parts, chunk_frames(spec), level, {"kind": spec.kind},
                        codec=codec)
    return d, {f"arrays.zarr/{spec.name}/{rel}": c for rel, c in files.items()}


def _steps_file(path: Path, table: pa.Table, level: int) -> dict[str, Any]:
    return _write_file(path, parquet_bytes(table, level))


def _episodes_file(path: Path, rows: list[dict[str, Any]], stats: dict[str, Any], level: int
                   ) -> dict[str, Any]:
    """The episode table's file, and the statistics of its language (into ``stats``)."""
    table = pa.Table.from_pylist(rows, schema=episode_schema())
    for k in EPISODE_LANGUAGE:
        st.update_field_stats(stats[k], None, table[k].combine_chunks())
    return _write_file(path, parquet_bytes(table, level))


def write_shard(root: Path, sid: int, start: int, batches: list[dict[str, Any]], rows: list[dict[str, Any]],
                fields: list[FieldSpec], schema: pa.Schema, codec: str, level: int,
                threads: bool = True) -> dict[str, Any]:
    """Write shard ``sid`` (its first step is global step ``start``) from step ``batches`` and
    episode ``rows``: staged, checksummed, then renamed into ``shards/`` in one step. Each data
    file is fsynced (the small ``zarr.json`` files are not); ``shards/`` itself is fsynced by the
    commit that lists the shard, once for all its shards. ``threads``: compressing, counting and
    encoding run in the pool's threads (the files are the same either way). Returns the record the
    next commit lists it from (id, start, steps, episodes, files, stats, rows)."""
    columns = [f for f in fields if not f.dense]
    dense = [f for f in fields if f.dense]
    name = shard_dir_name(sid)
    staging = root / STAGING / name
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    n = sum(b["_n"] for b in batches)
    stats = st.empty_dataset_stats(fields)
    checks: dict[str, Any] = {}
    dense_jobs: dict[str, Future] = {}
    files_jobs: dict[str, Future] = {}  # file -> its checksum entry
    stats_jobs: list[Future] = []  # text statistics, filled in place: mostly Arrow kernels, without the GIL
    try:
        if dense and n:
            # no global offsets inside a shard's files but the tables': shards stay relocatable (absorb)
            for rel, c in write_group(staging / "arrays.zarr", {"steps": n}).items():
                checks[f"arrays.zarr/{rel}"] = c
            for f in sorted(dense, key=lambda f: -int(np.prod(f.shape)) * f.np_dtype.itemsize):
                dense_jobs[f.name] = _submit(threads, _dense, staging / "arrays.zarr", f,
                                             [b[f.name] for b in batches], codec, level)
        cols: dict[str, Any] = {}
        for fld in schema:
            parts = [b[fld.name] for b in batches]
            if parts and isinstance(parts[0], np.ndarray):
                cols[fld.name] = pa.array(np.concatenate(parts), fld.type)
            else:
                cols[fld.name] = pa.concat_arrays(parts) if parts else pa.array([], fld.type)
        steps_table = pa.Table.from_pydict(cols, schema=schema)
        files_jobs["steps.parquet"] = _submit(threads, _steps_file, staging / "steps.parquet", steps_table,
                                              level)
        for f in columns:
            column = steps_table[f.name].combine_chunks()
            if f.dtype == "string":
                stats_jobs.append(_submit(threads, st.update_field_stats, stats["steps"][f.name], f, column))
            else:
                st.update_field_stats(stats["steps"][f.name], f, column)
        files_jobs["episodes.parquet"] = _submit(threads, _episodes_file, staging / "episodes.parquet", rows,
                                                 stats["episodes"], level)
        for rel, job in files_jobs.items():
            checks[rel] = job.result()
        for job in stats_jobs:
            job.result()
        for key, job in dense_jobs.items():
            stats["steps"][key], files = job.result()
            checks.update(files)
    finally:
        for job in [*dense_jobs.values(), *files_jobs.values(), *stats_jobs]:
            job.exception()  # no thread is still writing into staging when this returns or raises
    # staging belongs to no dataset until it is renamed: its statistics need no atomic replace
    text = compact_json(stats) + "\n"
    checks["stats.json"] = _write_file(staging / "stats.json", text.encode())
    # Checksums of every file in path order, then the finished shard moves into place in one rename.
    listed = {f"{SHARDS}/{name}/{rel}": checks[rel] for rel in sorted(checks, key=lambda r: r.split("/"))}
    (root / SHARDS).mkdir(exist_ok=True)
    os.replace(staging, root / SHARDS / name)
    return {"id": sid, "start": start, "steps": n, "episodes": len(rows),
            "files": listed, "stats": stats, "rows": rows}


def parquet_bytes(table: pa.Table, level: int) -> bytes:
    """``table`` as a shard's Parquet file (zstd at ``level``, page checksums)."""
    sink = io.BytesIO()
    pq.write_table(table, sink, compression="zstd", compression_level=level,
                   write_page_checksum=True, row_group_size=16384)
    return sink.getvalue()
