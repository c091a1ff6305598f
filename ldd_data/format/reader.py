"""The reader of a native dataset directory (manifest.json + shards/): ``LocalDataset``, the
only code that reads one. The interface it implements, and its value conventions, are
``dataset.Dataset``'s; its dense arrays are read by ``zarr_read`` (our layout) or zarr-python.
"""
from __future__ import annotations

import bisect
import os
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor
from enum import Enum
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .cache import LRU
from .dataset import Dataset, column_to_numpy
from .decode_threads import Pending
from .files import DatasetError, read_json
from .manifest import MANIFEST, SHARDS, check_manifest, shard_dir_name
from .schema import STEP_RESERVED, FieldSpec, episode_schema, step_schema
from .zarr_read import open_fast


class PlanKind(Enum):
    """Where ``read_into`` copies a field of one shard from (see ``LocalDataset._read_plan``)."""
    COLUMN = "column"  # a converted step-table column, or a text field's ids: numpy, sliced
    FAST = "fast"      # a dense array our reader opened: ``read_into`` straight into the batch
    ZARR = "zarr"      # a dense array of another layout: read through zarr-python


# the members as module constants: read_into compares them per field and shard piece
_COLUMN, _FAST, _ZARR = PlanKind.COLUMN, PlanKind.FAST, PlanKind.ZARR


class LocalDataset(Dataset):
    """A native dataset directory (manifest.json + shards/)."""

    def __init__(self, path: str | Path, cache_shards: int = 4, chunk_cache_bytes: int = 32 << 20):
        self.root = Path(path)
        mpath = self.root / MANIFEST
        if not self.root.is_dir():
            raise DatasetError(f"{self.root}: no such dataset directory")
        self.manifest = read_json(mpath)
        problems = check_manifest(self.manifest)
        if problems:
            raise DatasetError(f"{mpath}: " + "; ".join(problems))
        self.fields = [FieldSpec.from_json(f) for f in self.manifest["fields"]]
        self.shards = self.manifest["shards"]
        self._starts = [s["start"] for s in self.shards]
        self._tables = LRU(cache_shards)      # shard -> its step table
        self._converted = LRU(cache_shards)   # shard -> its step columns as numpy / lists
        self._plans = LRU(cache_shards)       # (shard, names) -> where read_into copies from
        self._arrays: dict[tuple[int, str], Any] = {}
        self._chunk_cache_bytes = chunk_cache_bytes
        self._chunk_cache_chunks: int | None = None
        self._decode_threads = 0
        self._pool = None  # ((pid, threads), executor): a forked DataLoader worker makes its own

    def __repr__(self) -> str:
        return f"LocalDataset({str(self.root)!r}, episodes={self.num_episodes}, steps={self.num_steps})"

    def shard_path(self, shard: dict[str, Any]) -> Path:
        return self.root / SHARDS / shard_dir_name(shard["id"])

    def _read_parquet(self, path: Path, columns: list[str] | None = None) -> pa.Table:
        try:
            return pq.read_table(path, columns=columns, page_checksum_verification=True)
        except FileNotFoundError:
            raise DatasetError(f"{path}: missing") from None
        except (OSError, pa.ArrowException) as e:
            raise DatasetError(f"{path}: unreadable Parquet ({e})") from None

    @cached_property
    def episodes(self) -> pa.Table:
        parts = [self._read_parquet(self.shard_path(s) / "episodes.parquet") for s in self.shards]
        table = pa.concat_tables(parts) if parts else episode_schema().empty_table()
        if table.num_rows:
            table = table.sort_by("offset")
        return table

    def _step_table(self, k: int) -> pa.Table:
        return self._tables.get(k, lambda: self._load_step_table(k))

    def _load_step_table(self, k: int, columns: list[str] | None = None) -> pa.Table:
        path = self.shard_path(self.shards[k]) / "steps.parquet"
        t = self._read_parquet(path, columns)
        if t.num_rows != self.shards[k]["steps"]:
            raise DatasetError(f"{path}: {t.num_rows} rows, manifest says {self.shards[k]['steps']}")
        return t

    def array(self, k: int, name: str, fast: bool = True):
        """The array of field ``name`` in shard number ``k`` (opened once): our fast reader for
        the layout our writer makes, zarr-python otherwise (or with ``fast=False``)."""
        a = self._arrays.get((k, name, fast))
        if a is None:
            self._check_array(k, name)
            import zarr  # only here: ~0.5 s to import, and only arrays of another layout need it
            path = self.shard_path(self.shards[k]) / "arrays.zarr"
            if fast:
                a = open_fast(path / name, self._chunk_cache_bytes, self._chunk_cache_chunks)
                if a is not None:
                    self._arrays[(k, name, fast)] = a
                    return a
            try:
                a = zarr.open_array(store=zarr.storage.LocalStore(path, read_only=True), path=name,
                                    zarr_format=3, mode="r")
            except Exception as e:  # zarr raises several types for a missing or broken array
                raise DatasetError(f"{path / name}: cannot open Zarr array "
                                   f"({type(e).__name__}: {e})") from None
            self._arrays[(k, name, fast)] = a
        return a

    @cached_property
    def _array_files(self) -> dict[tuple[str, str], list[tuple[str, int]]]:
        """(shard folder, field) -> the array's files and their sizes, as the manifest lists them."""
        out: dict[tuple[str, str], list[tuple[str, int]]] = {}
        for rel, info in self.manifest["files"].items():
            parts = rel.split("/")
            if len(parts) > 4 and parts[0] == SHARDS and parts[2] == "arrays.zarr":
                out.setdefault((parts[1], parts[3]), []).append((rel, int(info["bytes"])))
        return out

    def _check_array(self, k: int, name: str) -> None:
        """Cheap checks before shard ``k``'s array of field ``name`` is first read (a few stats and
        one small JSON): each file has the size the manifest lists, and ``zarr.json`` declares the
        field's shape and data type. Without them two swapped files of a shard (same codec, same
        chunking) read as each other's data without an error; ``validate`` checks the hashes."""
        shard = self.shards[k]
        d = self.shard_path(shard) / "arrays.zarr" / name
        for rel, want in self._array_files.get((shard_dir_name(shard["id"]), name), ()):
            try:
                size = os.stat(self.root / rel).st_size
            except FileNotFoundError:
                raise DatasetError(f"{self.root / rel}: missing (listed in the manifest)") from None
            if size != want:
                raise DatasetError(f"{self.root / rel}: {size} bytes, the manifest says {want} (a file "
                                   f"swapped, truncated or rewritten; ldd-data validate checks every file)")
        f = self._spec.get(name)
        if f is None or not f.dense:
            raise DatasetError(f"{d}: {name!r} is not a dense field of {self.root}")
        meta = d / "zarr.json"
        try:
            a = read_json(meta)
        except DatasetError:
            raise
        except (OSError, ValueError) as e:
            raise DatasetError(f"{meta}: unreadable ({e})") from None
        want_shape = [shard["steps"], *f.shape]
        if not isinstance(a, dict) or a.get("shape") != want_shape or a.get("data_type") != f.dtype:
            got = (a.get("shape"), a.get("data_type")) if isinstance(a, dict) else a
            raise DatasetError(f"{meta}: declares shape and type {got}, field {name!r} of shard "
                               f"{shard['id']} is {(want_shape, f.dtype)} (a swapped or foreign array)")

    @cached_property
    def _spec(self) -> dict[str, FieldSpec]:
        return {f.name: f for f in self.fields}

    def set_chunk_cache(self, max_chunks: int | None = None) -> None:
        """Keep at most ``max_chunks`` decoded chunks per dense array (None: only the byte limit).
        A sequential reader (a training stream) needs a few per read position; a small cache
        recycles its buffers sooner, and fresh buffers cost page faults."""
        self._chunk_cache_chunks = max_chunks
        for a in self._arrays.values():
            if hasattr(a, "set_cache"):
                a.set_cache(max_chunks=max_chunks)

    def set_decode_threads(self, n: int) -> None:
        """Decode chunks ahead on ``n`` threads of their own when asked (``decode_ahead``); 0: off
        (every chunk is decoded by the reading thread when a read reaches it)."""
        self._decode_threads = max(0, int(n))

    def _executor(self):
        key = (os.getpid(), self._decode_threads)
        if self._pool is None or self._pool[0] != key:
            if self._pool is not None and self._pool[0][0] == key[0]:
                self._pool[1].shutdown(wait=False)  # its queued runs still finish
            self._pool = (key, ThreadPoolExecutor(self._decode_threads, thread_name_prefix="ldd-decode"))
        return self._pool[1]

    def decode_ahead(self, spans: Iterable[tuple[int, int]], names: Iterable[str]) -> None:
        """Start decoding, on the decode threads, the chunks of dense fields ``names`` that reading
        steps ``spans`` ([start, stop) pairs) will need: a later ``read_into`` then copies instead
        of decoding. Only a hint: nothing is raised here; a read raises what serial reading would."""
        if self._decode_threads < 1:
            return
        spec = {f.name: f for f in self.fields}
        dense = [n for n in names if n in spec and spec[n].dense]
        items: list[tuple] = []
        for start, stop in spans:
            if not 0 <= start < stop <= self.num_steps:
                continue
            for k, lo, hi, _ in self._pieces(start, stop):
                for n in dense:
                    try:
                        a = self.array(k, n)
                    except Exception:  # left for the read to report
                        continue
                    if hasattr(a, "plan_ahead"):
                        items.extend(a.plan_ahead(lo, hi))
        if items:
            # one task per thread, each a run of chunks in reading order: a future per ~50 us
            # chunk would cost about as much Python (under the GIL) as the decode it moves
            Pending.submit_groups(self._executor(), items, self._decode_threads)

    def _step_columns(self, k: int, names: Iterable[str], text: Iterable[str] = ()) -> dict[str, Any]:
        """Shard ``k``'s step columns ``names`` converted to numpy / lists, and its text columns
        ``text`` as ids (under ``("codes", name)``; see ``_text_codes``), each made once (windows
        then just slice). Only what is missing is read from Parquet, in one read."""
        conv = self._converted.get(k, dict)
        missing = [n for n in names if n not in conv]
        missing_text = [n for n in text if ("codes", n) not in conv]
        if missing or missing_text:
            t = self._tables.peek(k)
            if t is None:
                t = self._load_step_table(k, list(dict.fromkeys(missing + missing_text)))
            for n in missing:
                conv[n] = column_to_numpy(t[n], t.schema.field(n).type)
            for n in missing_text:
                conv[("codes", n)] = self._text_codes(n, t[n])
        return conv

    def _text_codes(self, name: str, col: pa.ChunkedArray) -> np.ndarray:
        """A text column as int32 ids into ``text_values(name)`` (-1: null): Arrow
        dictionary-encodes it, so only its distinct strings become Python objects."""
        enc = (col.combine_chunks() if col.num_chunks != 1 else col.chunk(0)).dictionary_encode()
        gids = np.append(self._ids_of(name, enc.dictionary.to_pylist()), np.int32(-1))
        return gids[enc.indices.fill_null(-1).to_numpy(zero_copy_only=False)]  # null -> -1 -> the -1

    def _text_codes_shard(self, k: int, name: str) -> np.ndarray:
        return self._step_columns(k, (), (name,))[("codes", name)]

    def _pieces(self, start: int, stop: int):
        """(shard number, lo, hi, position in the request) of each shard piece of ``[start, stop)``."""
        k = max(0, bisect.bisect_right(self._starts, start) - 1)
        pos = start
        while pos < stop:
            sh = self.shards[k]
            lo, hi = pos - sh["start"], min(stop, sh["start"] + sh["steps"]) - sh["start"]
            yield k, lo, hi, pos - start
            pos = sh["start"] + hi
            k += 1

    direct_reads = True
    decodes_ahead = True

    def text_codes(self, start: int, stop: int, name: str) -> np.ndarray:
        self._check_range(start, stop)
        self._text_dict(name)
        out = np.empty(stop - start, np.int32)
        for k, lo, hi, at in self._pieces(start, stop):
            out[at:at + hi - lo] = self._text_codes_shard(k, name)[lo:hi]
        return out

    def _read_plan(self, k: int, names: tuple[str, ...]) -> list[tuple[str, PlanKind, Any]]:
        """What ``read_into`` copies from for shard ``k``: (name, COLUMN, numpy column or text
        ids) or (name, FAST, our array) or (name, ZARR, field spec: a zarr-python array), looked
        up once."""
        def build():
            spec = {f.name: f for f in self.fields}
            unknown = [n for n in names if n not in spec and n not in STEP_RESERVED]
            if unknown:
                raise KeyError(f"{self.name}: no fields {unknown}; it has {list(spec)}")
            cols = [n for n in names if n not in spec or (not spec[n].dense and spec[n].kind != "text")]
            text = [n for n in names if n in spec and spec[n].kind == "text"]
            c = self._step_columns(k, cols, text) if cols or text else {}
            plan = []
            for n in names:
                f = spec.get(n)
                if f is None or not f.dense:
                    plan.append((n, _COLUMN, c[("codes", n)] if f is not None and f.kind == "text" else c[n]))
                else:
                    a = self.array(k, n)
                    plan.append((n, _FAST, a) if hasattr(a, "read_into") else (n, _ZARR, f))
            return plan
        return self._plans.get((k, names), build)

    def read_into(self, start: int, stop: int, out: dict[str, np.ndarray]) -> None:
        self._check_range(start, stop)
        names = tuple(out)
        for k, lo, hi, at in self._pieces(start, stop):
            m = hi - lo
            for n, kind, a in self._read_plan(k, names):
                if kind is _COLUMN:
                    out[n][at:at + m] = a[lo:hi]
                elif kind is _ZARR:
                    out[n][at:at + m] = self._read_dense(k, a, lo, hi)
                else:
                    try:
                        a.read_into(lo, hi, out[n][at:at + m])
                    except DatasetError:
                        raise
                    except Exception as e:  # checksum, decompression or missing-chunk errors
                        path = self.shard_path(self.shards[k]) / "arrays.zarr" / n
                        raise DatasetError(f"{path}: corrupt or missing data "
                                           f"({type(e).__name__}: {e})") from None

    def steps(self, start: int, stop: int, fields: Iterable[str] | None = None) -> dict[str, Any]:
        self._check_range(start, stop)
        dense, cols = self._select(fields)
        names = self._column_names(cols)
        parts: dict[str, list] = {n: [] for n in names + [f.name for f in dense]}
        for k, lo, hi, _ in self._pieces(start, stop):
            c = self._step_columns(k, names)
            for n in names:
                parts[n].append(c[n][lo:hi])
            for f in dense:
                parts[f.name].append(self._read_dense(k, f, lo, hi))
        if not parts["t"]:
            return super().steps(start, stop, fields)
        parts_dense = {f.name for f in dense}
        out: dict[str, Any] = {}
        for n, p in parts.items():
            if len(p) == 1:  # a copy: the pieces are views of cached columns
                out[n] = p[0].copy() if isinstance(p[0], np.ndarray) and n not in parts_dense else p[0]
            elif isinstance(p[0], list):
                out[n] = [v for piece in p for v in piece]
            else:
                out[n] = np.concatenate(p)
        return out

    def _read_dense(self, k: int, f: FieldSpec, lo: int, hi: int) -> np.ndarray:
        try:
            return self.array(k, f.name)[lo:hi]
        except DatasetError:
            raise
        except Exception as e:  # checksum, decompression or missing-chunk errors
            path = self.shard_path(self.shards[k]) / "arrays.zarr" / f.name
            raise DatasetError(f"{path}: corrupt or missing data ({type(e).__name__}: {e})") from None

    def read(self, start: int, stop: int, fields: Iterable[str] | None = None):
        self._check_range(start, stop)
        dense, cols = self._select(fields)
        names = self._column_names(cols)
        tables: list[pa.Table] = []
        dpieces: dict[str, list] = {f.name: [] for f in dense}
        k = max(0, bisect.bisect_right(self._starts, start) - 1)
        pos = start
        while pos < stop:
            sh = self.shards[k]
            lo, hi = pos - sh["start"], min(stop, sh["start"] + sh["steps"]) - sh["start"]
            tables.append(self._step_table(k).slice(lo, hi - lo).select(names))
            for f in dense:
                dpieces[f.name].append(self._read_dense(k, f, lo, hi))
            pos = sh["start"] + hi
            k += 1
        table = (pa.concat_tables(tables) if tables
                 else step_schema(self.fields).empty_table().select(names))
        out = {}
        for f in dense:
            parts = dpieces[f.name]
            out[f.name] = (parts[0] if len(parts) == 1 else
                           np.concatenate(parts) if parts else np.zeros((0, *f.shape), f.np_dtype))
        return table, out
