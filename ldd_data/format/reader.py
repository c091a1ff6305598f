"""The reader: the only code that reads a native dataset directory.

Step values come back as numpy arrays (dense fields ``[n, *shape]``, numeric columns ``[n]``) and
lists of ``str | None`` (text). Null numeric values read as -1 (integers) or NaN (floats);
``action_source`` says which actions are real.
"""
from __future__ import annotations

import bisect
import json
from collections import OrderedDict
from functools import cached_property
from itertools import islice
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .files import DatasetError, read_json
from .manifest import MANIFEST, SHARDS, check_manifest, shard_dir_name
from .zarr_shard import Pending, open_fast
from .schema import STEP_RESERVED, FieldSpec, episode_schema, step_schema


def column_to_numpy(col: pa.Array | pa.ChunkedArray, typ: pa.DataType):
    """Step-table column -> numpy (numeric, nulls filled) or list (strings)."""
    if pa.types.is_string(typ) or pa.types.is_large_string(typ):
        return col.to_pylist()
    if col.null_count:
        fill = np.nan if pa.types.is_floating(typ) else (False if pa.types.is_boolean(typ) else -1)
        col = col.fill_null(pa.scalar(fill, typ) if not isinstance(fill, float) else fill)
    return np.asarray(col.to_numpy(zero_copy_only=False)).astype(typ.to_pandas_dtype(), copy=False)


class LRU:
    """A small least-recently-used cache of built values (decoded tables, converted columns)."""

    def __init__(self, maxsize: int):
        self.maxsize = maxsize
        self._d: OrderedDict = OrderedDict()

    def get(self, key, build):
        v = self._d.get(key)
        if v is None:
            v = self._d[key] = build()
            if len(self._d) > self.maxsize:
                self._d.popitem(last=False)
        else:
            self._d.move_to_end(key)
        return v

    def peek(self, key):
        """The cached value or None, without building or reordering."""
        return self._d.get(key)


class Dataset:
    """What every dataset offers, wherever it is stored (native directory, exported folder, Hub)."""

    manifest: dict[str, Any]
    fields: list[FieldSpec]

    # -- to provide
    @property
    def episodes(self) -> pa.Table:  # sorted by offset
        raise NotImplementedError

    def read(self, start: int, stop: int, fields: Iterable[str] | None = None
             ) -> tuple[pa.Table, dict[str, np.ndarray]]:
        """Steps ``[start, stop)`` as stored: the step-table columns (Arrow, nulls kept) and the
        dense fields (numpy), in global order (episodes back to back, as the offsets say)."""
        raise NotImplementedError

    # -- shared
    def steps(self, start: int, stop: int, fields: Iterable[str] | None = None) -> dict[str, Any]:
        """Steps ``[start, stop)`` as numpy arrays and string lists (see the module docstring)."""
        table, dense = self.read(start, stop, fields)
        out: dict[str, Any] = {n: column_to_numpy(table[n], table.schema.field(n).type) for n in table.column_names}
        out.update(dense)
        return out

    # Text as ids: each distinct string of a text field gets one id per Dataset object, so a
    # consumer (a tokenizer) can work per distinct string instead of per step.
    def text_values(self, name: str) -> list[str]:
        """The distinct strings of text field ``name`` that ``text_codes`` ids refer to (so far;
        the list grows as reads reach new strings; do not modify it)."""
        return self._text_dict(name)[1]

    def text_codes(self, start: int, stop: int, name: str) -> np.ndarray:
        """Steps ``[start, stop)`` of text field ``name`` as int32 ids into ``text_values(name)``;
        -1 where the value is null."""
        return self._codes_of(name, self.steps(start, stop, [name])[name])

    def _text_dict(self, name: str) -> tuple[dict[str, int], list[str]]:
        d = self.__dict__.setdefault("_text_dicts", {})
        if name not in d:
            if name not in {f.name for f in self.fields if f.kind == "text"}:
                raise KeyError(f"{self.name}: no text field {name!r}")
            d[name] = ({}, [])
        return d[name]

    def _ids_of(self, name: str, values: list) -> np.ndarray:
        """Ids of distinct ``values`` (strings), adding new ones to the field's dictionary."""
        ids, vals = self._text_dict(name)
        n0 = len(ids)
        out = np.fromiter((ids.setdefault(v, len(ids)) for v in values), np.int32, len(values))
        vals.extend(islice(ids, n0, None))  # the keys added, in id order (dicts keep insertion order)
        return out

    def _codes_of(self, name: str, texts: list) -> np.ndarray:
        distinct = list(dict.fromkeys(t for t in texts if t is not None))
        local = {v: i for v, i in zip(distinct, self._ids_of(name, distinct).tolist())}
        return np.fromiter((-1 if t is None else local[t] for t in texts), np.int32, len(texts))

    def read_into(self, start: int, stop: int, out: dict[str, np.ndarray]) -> None:
        """Write steps ``[start, stop)`` into the caller's arrays (each ``[stop - start, ...]``,
        e.g. views of a batch): dense fields and numeric step columns as ``steps`` gives them,
        text fields as ``text_codes`` ids (int32)."""
        text = {f.name for f in self.fields if f.kind == "text"}
        data = self.steps(start, stop, [n for n in out if n not in STEP_RESERVED])  # one read
        for n, a in out.items():
            a[...] = self._codes_of(n, data[n]) if n in text else data[n]

    direct_reads = False  # True where read_into of a few steps is cheap (no per-call table work)

    def _check_range(self, start: int, stop: int) -> None:
        if not 0 <= start <= stop <= self.num_steps:
            raise IndexError(f"{self.name}: steps [{start}, {stop}) outside [0, {self.num_steps})")

    def _column_names(self, cols: list[FieldSpec]) -> list[str]:
        return ["episode_id", "t"] + [f.name for f in cols] + ["action_source", "reward", "done", "timestamp"]

    @property
    def name(self) -> str:
        return self.manifest["name"]

    @property
    def num_steps(self) -> int:
        return int(self.manifest["counts"]["steps"])

    @property
    def num_episodes(self) -> int:
        return int(self.manifest["counts"]["episodes"])

    @property
    def field_names(self) -> list[str]:
        return [f.name for f in self.fields]

    @cached_property
    def _index(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[int, int]]:
        ep = self.episodes
        ids = ep["episode_id"].to_numpy()
        offs = ep["offset"].to_numpy()
        lens = ep["length"].to_numpy()
        return ids, offs, lens, {int(e): i for i, e in enumerate(ids)}

    def episode_ids(self, split: str | None = None) -> list[int]:
        ep = self.episodes
        if split is not None:
            ep = ep.filter(pa.compute.equal(ep["split"], split))
        return ep["episode_id"].to_pylist()

    def episode_info(self, episode_id: int) -> dict[str, Any]:
        """The episode's row: language, outcome, provenance, metadata (parsed)."""
        i = self._row(episode_id)
        row = self.episodes.slice(i, 1).to_pylist()[0]
        row["metadata"] = json.loads(row["metadata"]) if row.get("metadata") else {}
        return row

    def _row(self, episode_id: int) -> int:
        try:
            return self._index[3][int(episode_id)]
        except KeyError:
            raise KeyError(f"{self.name}: no episode {episode_id}") from None

    def episode(self, episode_id: int, fields: Iterable[str] | None = None) -> dict[str, Any]:
        """All steps of one episode (a dict of arrays and string lists)."""
        i = self._row(episode_id)
        _, offs, lens, _ = self._index
        return self.steps(int(offs[i]), int(offs[i] + lens[i]), fields)

    def window(self, episode_id: int, t: int, length: int, fields: Iterable[str] | None = None) -> dict[str, Any]:
        """Steps ``t .. t+length-1`` of one episode (clipped to its end)."""
        i = self._row(episode_id)
        _, offs, lens, _ = self._index
        if not 0 <= t < lens[i]:
            raise IndexError(f"episode {episode_id} has {lens[i]} steps; no step {t}")
        return self.steps(int(offs[i] + t), int(offs[i] + min(lens[i], t + length)), fields)

    def _select(self, fields: Iterable[str] | None) -> tuple[list[FieldSpec], list[FieldSpec]]:
        spec = {f.name: f for f in self.fields}
        names = list(spec) if fields is None else list(fields)
        unknown = [n for n in names if n not in spec and n not in STEP_RESERVED]
        if unknown:
            raise KeyError(f"{self.name}: no fields {unknown}; it has {list(spec)}")
        chosen = [spec[n] for n in names if n in spec]
        return [f for f in chosen if f.dense], [f for f in chosen if not f.dense]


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
            import zarr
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
                raise DatasetError(f"{path / name}: cannot open Zarr array ({type(e).__name__}: {e})") from None
            self._arrays[(k, name, fast)] = a
        return a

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
        import os
        from concurrent.futures import ThreadPoolExecutor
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

    def text_codes(self, start: int, stop: int, name: str) -> np.ndarray:
        self._check_range(start, stop)
        self._text_dict(name)
        out = np.empty(stop - start, np.int32)
        for k, lo, hi, at in self._pieces(start, stop):
            out[at:at + hi - lo] = self._text_codes_shard(k, name)[lo:hi]
        return out

    def _read_plan(self, k: int, names: tuple[str, ...]) -> list[tuple[str, int, Any]]:
        """What ``read_into`` copies from for shard ``k``: (name, 0, numpy column or text ids) or
        (name, 1, fast array) or (name, 2, field spec: a zarr-python array), looked up once."""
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
                    plan.append((n, 0, c[("codes", n)] if f is not None and f.kind == "text" else c[n]))
                else:
                    a = self.array(k, n)
                    plan.append((n, 1, a) if hasattr(a, "read_into") else (n, 2, f))
            return plan
        return self._plans.get((k, names), build)

    def read_into(self, start: int, stop: int, out: dict[str, np.ndarray]) -> None:
        self._check_range(start, stop)
        names = tuple(out)
        for k, lo, hi, at in self._pieces(start, stop):
            m = hi - lo
            for n, kind, a in self._read_plan(k, names):
                if kind == 0:
                    out[n][at:at + m] = a[lo:hi]
                elif kind == 2:
                    out[n][at:at + m] = self._read_dense(k, a, lo, hi)
                else:
                    try:
                        a.read_into(lo, hi, out[n][at:at + m])
                    except DatasetError:
                        raise
                    except Exception as e:  # checksum, decompression or missing-chunk errors
                        path = self.shard_path(self.shards[k]) / "arrays.zarr" / n
                        raise DatasetError(f"{path}: corrupt or missing data ({type(e).__name__}: {e})") from None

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


def open_dataset(path_or_repo_id: str | Path, revision: str | None = None) -> Dataset:
    """Open a native dataset directory, an exported Hub folder, or a Hub repo id."""
    p = Path(path_or_repo_id)
    if (p / MANIFEST).exists():
        return LocalDataset(p)
    from ..hub import EXPORT_MANIFEST, HubDataset, resolve_repo
    if (p / EXPORT_MANIFEST).exists():
        return HubDataset(p)
    if p.exists():
        raise DatasetError(f"{p}: neither a dataset ({MANIFEST}) nor an exported folder ({EXPORT_MANIFEST})")
    return HubDataset(resolve_repo(str(path_or_repo_id), revision))
