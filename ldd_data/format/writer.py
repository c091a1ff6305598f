"""TrajectoryWriter: the only code that writes a dataset.

Durability model (docs/format.md, "Commits"): data goes into immutable shard directories; a shard
belongs to the dataset only once ``manifest.json`` lists it, and the manifest is replaced
atomically. Whatever happens to the process, a reader sees the last committed manifest and files
that match its checksums. Shards a dead writer left unlisted are removed when the next writer opens.

Units: an episode, or a source (a file being ingested) holding several episodes, is committed
whole or not at all, so a failed or interrupted source leaves nothing behind and is retried on resume.
"""
from __future__ import annotations

import io
import json
import os
import shutil
import time
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from .. import __version__
from . import statistics as st
from .files import (DatasetError, WriterLock, atomic_write_json, fsync_dir, read_json, sha256_bytes,
                    sha256_file, write_bytes_durable)
from .schema import (ACTION_SOURCE_RE, EPISODE_LANGUAGE, FORMAT_VERSION, LZ4_SINCE, Episode,
                     FieldSpec, Provenance, SchemaError, episode_schema, normalise_fields, step_schema,
                     version_tuple)
from .manifest import MANIFEST, SHARDS, check_manifest, shard_dir_name
from .zarr_shard import CODECS, write_array, write_group

SPLIT_RE = __import__("re").compile(r"^[A-Za-z0-9_]+$")
CHUNK_BYTES = 128 * 1024  # uncompressed bytes per Zarr chunk: a few windows per read


class WriterError(DatasetError):
    pass


def _chunk_frames(spec: FieldSpec) -> int:
    frame = int(np.prod(spec.shape)) * spec.np_dtype.itemsize
    return max(1, min(1 << 16, CHUNK_BYTES // max(frame, 1)))


class EpisodeHandle:
    """Streams one episode's steps into the writer; memory stays bounded by the shard size."""

    def __init__(self, writer: "TrajectoryWriter", episode_id: int, offset: int, header: dict[str, Any],
                 mark: dict[str, int]):
        self.writer, self.episode_id, self.offset, self.header = writer, episode_id, offset, header
        self.length = 0
        self.closed = False
        self._mark = mark

    def append(self, steps: dict[str, Any]) -> None:
        """Add a batch of steps: a dict of per-step values, all of the same length."""
        if self.closed:
            raise WriterError(f"episode {self.episode_id} is already finished")
        self.writer._append(self, steps)

    def finish(self, **outcome) -> int:
        """End the episode (outcome keys: won, score, death, metadata); returns its id."""
        if self.closed:
            raise WriterError(f"episode {self.episode_id} is already finished")
        if self.length == 0:
            raise WriterError(f"episode {self.episode_id} has no steps; an episode needs at least one")
        for k, v in outcome.items():
            if k not in ("won", "score", "death", "metadata"):
                raise WriterError(f"unknown outcome key {k!r}")
            if k == "metadata":
                self.header["metadata"] = {**(self.header.get("metadata") or {}), **v}
            else:
                self.header[k] = v
        self.writer._finish(self)
        self.closed = True
        return self.episode_id

    def abort(self) -> None:
        """Forget this episode's steps."""
        if not self.closed:
            self.writer._abort_episode(self)
            self.closed = True


class TrajectoryWriter:
    """Append episodes to a dataset directory (created, or resumed when it exists).

    >>> with TrajectoryWriter(path, fields=[FieldSpec("tty_chars", "uint8", (24, 80))]) as w:
    ...     with w.source(sha256, path="a.ttyrec", converter="ldd.ttyrec", licence="NGPL"):
    ...         w.add_episode(Episode(steps={...}, source="ttyrec"))
    """

    def __init__(self, path: str | os.PathLike, fields=None, name: str | None = None,
                 shard_bytes: int = 64 << 20, commit_interval: float = 60.0, compression_level: int = 3,
                 codec: str = "lz4"):
        self.set_codec(codec)
        self.root = Path(path)
        self.shard_bytes = int(shard_bytes)
        self.commit_interval = float(commit_interval)
        self.compression_level = compression_level
        self.root.mkdir(parents=True, exist_ok=True)
        self._lock = WriterLock(self.root)
        self._lock.acquire()
        try:
            self._open(fields, name)
        except BaseException:
            self._lock.release()
            raise
        self._last_commit = time.monotonic()
        self._reset_buffer()
        self._episode: EpisodeHandle | None = None
        self._source: dict[str, Any] | None = None
        self._pending: list[dict[str, Any]] = []  # flushed shards not yet in the manifest
        self._min_version = str(self.manifest["format_version"])
        self.closed = False

    def set_codec(self, codec: str) -> None:
        """The chunk codec of the dense arrays of shards written from now on: "lz4" (the default)
        decodes ~4x faster than "zstd" (decoding limits the training loader), "zstd" stores ~2.5x
        smaller. Shards of one dataset may differ (resume, absorb); readers decide per array. A
        setter so ingesters can pass it to the writers parallel workers open."""
        if codec not in CODECS:
            raise WriterError(f"codec {codec!r}: not one of {', '.join(CODECS)}")
        self.codec = codec

    # ------------------------------------------------------------------ opening and resuming
    def _open(self, fields, name) -> None:
        mpath = self.root / MANIFEST
        if mpath.exists():
            m = read_json(mpath)
            problems = check_manifest(m)
            if problems:
                raise WriterError(f"{mpath}: " + "; ".join(problems))
            have = normalise_fields(FieldSpec.from_json(f) for f in m["fields"])
            if fields is not None and normalise_fields(fields) != have:
                raise WriterError(f"{mpath}: dataset has fields {[f.name for f in have]} with other "
                                  f"specs than the ones given; write to a new dataset")
            self.fields = have
            self.manifest = m
            self._stats = self._load_stats()
        else:
            if fields is None:
                raise WriterError(f"{self.root}: no dataset here yet; pass fields= to create one")
            self.fields = normalise_fields(fields)
            now = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
            self.manifest = {
                "format": "ldd-trajectories", "format_version": FORMAT_VERSION,
                "name": name or self.root.name, "created_by": {"tool": "ldd", "version": __version__},
                "created_at": now, "updated_at": now, "commit": 0,
                "fields": [f.to_json() for f in self.fields], "splits": [],
                "counts": {"episodes": 0, "steps": 0, "splits": {}, "sources": {}},
                "next_episode_id": 0, "next_shard": 0, "shards": [], "files": {}, "stats": {}, "sources": {},
            }
            self._stats = self._empty_stats()
            self.manifest["stats"] = {scope: {k: st.summarise(v) for k, v in d.items()}
                                      for scope, d in self._stats.items()}
            atomic_write_json(mpath, self.manifest)  # an empty dataset is a dataset
        self.spec = {f.name: f for f in self.fields}
        self.dense = [f for f in self.fields if f.dense]
        self.columns = [f for f in self.fields if not f.dense]
        self._step_schema = step_schema(self.fields)
        self._remove_orphans()

    def _empty_stats(self) -> dict[str, Any]:
        steps = {f.name: st.new_field_stats(f) for f in self.fields}
        eps = {n: st.new_field_stats(FieldSpec(n, "string", (), "text")) for n in EPISODE_LANGUAGE}
        return {"steps": steps, "episodes": eps}

    def _load_stats(self) -> dict[str, Any]:
        total = self._empty_stats()
        for sh in self.manifest["shards"]:
            s = read_json(self.root / SHARDS / shard_dir_name(sh["id"]) / "stats.json")
            total = _merge_stats(total, s)
        return total

    def _remove_orphans(self) -> None:
        listed = {shard_dir_name(s["id"]) for s in self.manifest["shards"]}
        for d in (self.root / SHARDS, self.root / "_staging"):
            if d.is_dir():
                for child in d.iterdir():
                    if d.name == "_staging" or child.name not in listed:
                        shutil.rmtree(child, ignore_errors=True)

    # ------------------------------------------------------------------ public API
    @property
    def num_steps(self) -> int:
        """Steps written so far, committed or not."""
        return (self.manifest["counts"]["steps"] + sum(p["steps"] for p in self._pending)
                + self._buf_steps)

    def has_source(self, sha256: str) -> bool:
        """True when a source with this content hash is already committed (resume skips it)."""
        return sha256 in self.manifest["sources"] or any(s["sha256"] == sha256 for s in self._done_sources)

    @contextmanager
    def source(self, sha256: str, path: str | None = None, converter: str | None = None,
               converter_version: str | None = None, licence: str | None = None,
               **info) -> Iterator[dict[str, Any]]:
        """Everything added inside is one unit: committed together after the block, dropped on error."""
        if self._source is not None or self._episode is not None:
            raise WriterError("sources cannot nest, nor open inside an episode")
        if self.has_source(sha256):
            raise WriterError(f"source {path or sha256} is already in the dataset (check has_source first)")
        self._source = {"sha256": sha256, "path": path, "converter": converter,
                        "converter_version": converter_version, "licence": licence, "info": info,
                        "episodes": 0, "steps": 0, "mark": self._mark()}
        try:
            yield self._source
        except BaseException:
            self._drop_open_episode()
            self._rollback(self._source["mark"])
            self._source = None
            raise
        if self._episode is not None:
            self._drop_open_episode()
            self._rollback(self._source["mark"])
            self._source = None
            raise WriterError(f"source {path or sha256} ended with an unfinished episode; nothing kept")
        src, self._source = self._source, None
        self._done_sources.append(src)
        self._maybe_commit()

    def _drop_open_episode(self) -> None:
        """Forget the open episode's handle; the caller rolls its steps back with the source."""
        if self._episode is not None:
            self._episode.closed = True
            self._episode = None

    def begin_episode(self, source: str, split: str = "train", task=None, instruction=None, manual=None,
                      goal=None, provenance: Provenance | None = None, metadata=None) -> EpisodeHandle:
        if self._episode is not None:
            raise WriterError(f"episode {self._episode.episode_id} is still open")
        if not SPLIT_RE.match(split or ""):
            raise WriterError(f"split {split!r}: use letters, digits and _")
        if not source:
            raise WriterError("an episode needs a source name")
        prov = asdict(provenance) if provenance is not None else asdict(Provenance())
        if self._source is not None:  # provenance defaults to the open source
            s = self._source
            defaults = {"source_path": s["path"], "source_sha256": s["sha256"], "converter": s["converter"],
                        "converter_version": s["converter_version"], "licence": s["licence"]}
            prov = {k: prov[k] if prov[k] is not None else defaults[k] for k in prov}
        header = {"source": source, "split": split, "task": task, "instruction": instruction,
                  "manual": manual, "goal": goal, "won": None, "score": None, "death": None,
                  **prov, "metadata": metadata or {}}
        for k in EPISODE_LANGUAGE:
            if header[k] is not None and not isinstance(header[k], str):
                raise WriterError(f"episode {k} must be a string or None, got {type(header[k]).__name__}")
        mark = self._mark()
        eid = self._next_episode_id
        self._next_episode_id += 1
        self._episode = EpisodeHandle(self, eid, self.num_steps, header, mark)
        return self._episode

    def add_episode(self, episode: Episode) -> int:
        """Write a whole in-memory episode; returns its id."""
        h = self.begin_episode(episode.source, episode.split, episode.task, episode.instruction,
                               episode.manual, episode.goal, episode.provenance, episode.metadata)
        try:
            h.append(episode.steps)
            return h.finish(won=episode.won, score=episode.score, death=episode.death)
        except BaseException:
            h.abort()
            raise

    def commit(self) -> None:
        """Make everything finished so far durable (no unit may be open)."""
        if self._source is not None or self._episode is not None:
            raise WriterError("commit() with an open source or episode; finish it first")
        self._flush()
        self._commit()

    def absorb(self, *others: str | os.PathLike, remove: bool = False) -> dict[str, int]:
        """Add every committed shard of the datasets at ``others`` (same fields) in one commit.

        This is how parallel ingest merges: each worker writes its own dataset, then one process
        absorbs them all (one manifest merge). Arrays are hard-linked (copied across file systems);
        the small Parquet tables are rewritten with this dataset's episode ids and offsets. The
        others stay valid until the commit (nothing is kept if one of them is unusable); with
        ``remove=True`` they are deleted afterwards.
        """
        self.commit()
        mark = self._mark()
        total = {"episodes": 0, "steps": 0, "shards": 0, "sources": 0}
        try:
            for other in others:
                m = self._absorb_one(Path(other))
                total["episodes"] += m["counts"]["episodes"]
                total["steps"] += m["counts"]["steps"]
                total["shards"] += len(m["shards"])
                total["sources"] += len(m["sources"])
        except BaseException:
            self._rollback(mark)
            raise
        self._commit()
        if remove:
            for other in others:
                shutil.rmtree(other, ignore_errors=True)
        return total

    def _absorb_one(self, src: Path) -> dict[str, Any]:
        m = read_json(src / MANIFEST)
        problems = check_manifest(m)
        if problems:
            raise WriterError(f"{src / MANIFEST}: " + "; ".join(problems))
        if normalise_fields(FieldSpec.from_json(f) for f in m["fields"]) != self.fields:
            raise WriterError(f"{src}: its fields differ from {self.root}'s; cannot absorb")
        dup = [k for k in m["sources"] if self.has_source(k)]
        if dup:
            raise WriterError(f"{src}: {len(dup)} sources are already in {self.root} "
                              f"(e.g. {m['sources'][dup[0]].get('path') or dup[0]})")
        id_base = self._next_episode_id
        step_base = self.manifest["counts"]["steps"] + sum(p["steps"] for p in self._pending)
        if m["shards"]:
            self._need_version(str(m["format_version"]))  # its shards may hold lz4 arrays
        for sh in m["shards"]:
            self._absorb_shard(src, m, sh, id_base, step_base)
        self._next_episode_id = id_base + m["next_episode_id"]
        for sha, info in m["sources"].items():
            info = dict(info)
            self._done_sources.append({"sha256": sha, "path": info.pop("path", None),
                                       "converter": info.pop("converter", None),
                                       "converter_version": info.pop("converter_version", None),
                                       "licence": info.pop("licence", None), "episodes": info.pop("episodes", 0),
                                       "steps": info.pop("steps", 0), "info": info})
        return m

    def _absorb_shard(self, src: Path, m: dict, sh: dict, id_base: int, step_base: int) -> None:
        sid = self.manifest["next_shard"] + len(self._pending)
        name = shard_dir_name(sid)
        old = src / SHARDS / shard_dir_name(sh["id"])
        staging = self.root / "_staging" / name
        shutil.rmtree(staging, ignore_errors=True)
        staging.mkdir(parents=True)
        checks: dict[str, dict] = {}
        old_prefix = f"{SHARDS}/{shard_dir_name(sh['id'])}/"
        for rel, info in m["files"].items():
            if not rel.startswith(old_prefix) or rel.endswith(".parquet"):
                continue
            sub = rel[len(old_prefix):]
            dst = staging / sub
            dst.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.link(src / rel, dst)
            except OSError:
                shutil.copy2(src / rel, dst)
            if dst.stat().st_size != info["bytes"]:
                raise WriterError(f"{src / rel}: {dst.stat().st_size} bytes, its manifest says {info['bytes']}")
            checks[f"{SHARDS}/{name}/{sub}"] = info
        start = self.manifest["counts"]["steps"] + sum(p["steps"] for p in self._pending)
        try:
            steps = pq.read_table(old / "steps.parquet", page_checksum_verification=True)
            eps = pq.read_table(old / "episodes.parquet", page_checksum_verification=True)
        except (OSError, pa.ArrowException) as e:
            raise WriterError(f"{old}: unreadable shard table ({e})") from None
        steps = steps.set_column(0, steps.schema.field(0), pa.compute.add(steps["episode_id"], id_base))
        eps = eps.set_column(0, eps.schema.field(0), pa.compute.add(eps["episode_id"], id_base))
        i = eps.schema.get_field_index("offset")
        eps = eps.set_column(i, eps.schema.field(i), pa.compute.add(eps["offset"], step_base))
        for rel, table in (("steps.parquet", steps), ("episodes.parquet", eps)):
            data = self._parquet_bytes(table)
            write_bytes_durable(staging / rel, data)
            checks[f"{SHARDS}/{name}/{rel}"] = {"sha256": sha256_bytes(data), "bytes": len(data)}
        stats = read_json(staging / "stats.json")
        (self.root / SHARDS).mkdir(exist_ok=True)
        os.replace(staging, self.root / SHARDS / name)
        fsync_dir(self.root / SHARDS)
        rows = eps.select(["episode_id", "split", "source", "length"]).to_pylist()
        self._pending.append({"id": sid, "start": start, "steps": sh["steps"], "episodes": len(rows),
                              "files": checks, "stats": stats, "rows": rows})

    def close(self) -> None:
        if self.closed:
            return
        try:
            if self._episode is not None:
                self._episode.abort()
            self.commit()
        finally:
            self._lock.release()
            self.closed = True

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None and self._episode is not None:
            self._episode.abort()
        self.close()

    # ------------------------------------------------------------------ buffering
    def _reset_buffer(self) -> None:
        self._batches: list[dict[str, Any]] = []
        self._buf_steps = 0
        self._buf_bytes = 0
        self._rows: list[dict[str, Any]] = []  # finished episodes whose rows are not yet flushed
        self._done_sources: list[dict[str, Any]] = []
        self._next_episode_id = self.manifest["next_episode_id"]

    def _mark(self) -> dict[str, int]:
        return {"batches": len(self._batches), "rows": len(self._rows), "steps": self._buf_steps,
                "bytes": self._buf_bytes, "pending": len(self._pending),
                "episode_id": self._next_episode_id, "sources": len(self._done_sources)}

    def _convert(self, h: EpisodeHandle, steps: dict[str, Any]) -> dict[str, Any]:
        unknown = set(steps) - set(self.spec) - {"action_source", "reward", "timestamp"}
        if unknown:
            raise SchemaError(f"episode {h.episode_id}: unknown step fields {sorted(unknown)}")
        # action_source may be one string for the whole batch
        lengths = {k: len(v) for k, v in steps.items() if not (k == "action_source" and isinstance(v, str))}
        if not lengths or len(set(lengths.values())) != 1:
            raise SchemaError(f"episode {h.episode_id}: step fields need one common length, got {lengths}")
        n = next(iter(lengths.values()))
        batch: dict[str, Any] = {}
        nbytes = 0
        for f in self.dense:
            if f.name not in steps:
                raise SchemaError(f"episode {h.episode_id}: missing dense field {f.name!r}")
            a = np.asarray(steps[f.name])
            if a.shape != (n, *f.shape):
                raise SchemaError(f"episode {h.episode_id}: {f.name} has shape {a.shape}, "
                                  f"expected {(n, *f.shape)}")
            if a.dtype != f.np_dtype:
                if not np.can_cast(a.dtype, f.np_dtype, "same_kind"):
                    raise SchemaError(f"episode {h.episode_id}: {f.name} dtype {a.dtype} not castable to {f.dtype}")
                a = a.astype(f.np_dtype)
            batch[f.name] = np.ascontiguousarray(a)
            nbytes += a.nbytes
        for f in self.columns:
            v = steps.get(f.name)
            try:
                arr = pa.nulls(n, f.arrow_type) if v is None else _arrow(v, f.arrow_type)
            except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, ValueError) as e:
                raise SchemaError(f"episode {h.episode_id}: field {f.name}: {e}") from None
            batch[f.name] = arr
            nbytes += arr.nbytes
        action = batch["action"]
        src = steps.get("action_source")
        if src is None:
            src = "none" if action.null_count == n else "logged"
        src_arr = (pa.array(np.full(n, src, dtype=object), pa.string()) if isinstance(src, str)
                   else _arrow(src, pa.string()))
        for s in pc.unique(src_arr).to_pylist():
            if s is None or not ACTION_SOURCE_RE.match(s):
                raise SchemaError(f"episode {h.episode_id}: action_source {s!r} is not none, logged or pseudo:<id>")
        has_action = action.is_valid().to_numpy(zero_copy_only=False)
        says_none = pc.equal(src_arr, "none").to_numpy(zero_copy_only=False)
        if np.any(has_action == says_none):
            raise SchemaError(f"episode {h.episode_id}: action_source must be 'none' exactly where action is null")
        batch["action_source"] = src_arr
        for k, typ in (("reward", pa.float32()), ("timestamp", pa.float64())):
            v = steps.get(k)
            batch[k] = pa.nulls(n, typ) if v is None else _arrow(v, typ)
        batch["episode_id"] = np.full(n, h.episode_id, np.int64)
        batch["t"] = np.arange(h.length, h.length + n, dtype=np.int64)
        batch["done"] = np.zeros(n, bool)
        batch["_n"] = n
        batch["_bytes"] = nbytes
        return batch

    def _append(self, h: EpisodeHandle, steps: dict[str, Any]) -> None:
        batch = self._convert(h, steps)
        if batch["_n"] == 0:
            return
        # Flush before adding, never after: the episode's last step stays buffered until finish().
        if self._buf_bytes >= self.shard_bytes:
            self._flush_for_space()
        self._batches.append(batch)
        self._buf_steps += batch["_n"]
        self._buf_bytes += batch["_bytes"]
        h.length += batch["_n"]

    def _finish(self, h: EpisodeHandle) -> None:
        self._batches[-1]["done"][-1] = True
        row = {"episode_id": h.episode_id, "length": h.length, "offset": h.offset, **h.header}
        row["metadata"] = json.dumps(row["metadata"] or {}, ensure_ascii=False, sort_keys=True, default=str)
        self._rows.append(row)
        self._episode = None
        if self._source is not None:
            self._source["episodes"] += 1
            self._source["steps"] += h.length
        else:
            self._maybe_commit()

    def _abort_episode(self, h: EpisodeHandle) -> None:
        self._episode = None
        if self._source is None:
            self._rollback(h._mark)
        elif len(self._pending) > h._mark["pending"]:
            # Part of the episode is in a shard that also holds earlier episodes of this source.
            raise WriterError(f"episode {h.episode_id} spans a flushed shard; abort the whole source")
        else:
            self._truncate(h._mark)

    def _truncate(self, mark: dict[str, int]) -> None:
        del self._batches[mark["batches"]:]
        del self._rows[mark["rows"]:]
        del self._done_sources[mark["sources"]:]
        self._buf_steps, self._buf_bytes = mark["steps"], mark["bytes"]
        self._next_episode_id = mark["episode_id"]

    def _rollback(self, mark: dict[str, int]) -> None:
        """Drop the open unit: its buffered steps and any shards it flushed (never committed)."""
        for p in self._pending[mark["pending"]:]:
            shutil.rmtree(self.root / SHARDS / shard_dir_name(p["id"]), ignore_errors=True)
        if len(self._pending) > mark["pending"]:
            # Shards flushed inside the unit started from an empty buffer (see _flush_for_space).
            del self._pending[mark["pending"]:]
            self._batches, self._rows, self._buf_steps, self._buf_bytes = [], [], 0, 0
            del self._done_sources[mark["sources"]:]
            self._next_episode_id = mark["episode_id"]
        else:
            self._truncate(mark)

    def _flush_for_space(self) -> None:
        unit = self._source or (self._episode and {"mark": self._episode._mark})
        mark = unit["mark"] if unit else None
        if mark and len(self._pending) == mark["pending"] and mark["batches"] > 0:
            # Commit the finished work before the unit so that pending shards hold only the unit.
            head, tail = self._batches[:mark["batches"]], self._batches[mark["batches"]:]
            rows, later_rows = self._rows[:mark["rows"]], self._rows[mark["rows"]:]
            srcs, later_srcs = self._done_sources[:mark["sources"]], self._done_sources[mark["sources"]:]
            self._write_shard(head, rows)
            self._done_sources = srcs
            self._commit()
            self._batches, self._rows, self._done_sources = tail, later_rows, later_srcs
            self._buf_steps = sum(b["_n"] for b in tail)
            self._buf_bytes = sum(b["_bytes"] for b in tail)
            # Marks of the open unit now refer to an empty buffer start.
            head_steps = sum(b["_n"] for b in head)
            head_bytes = sum(b["_bytes"] for b in head)
            for m in filter(None, [self._source and self._source["mark"],
                                   self._episode and self._episode._mark]):
                m.update(batches=m["batches"] - len(head), rows=m["rows"] - len(rows),
                         steps=m["steps"] - head_steps, bytes=m["bytes"] - head_bytes, pending=0,
                         sources=m["sources"] - len(srcs))
        self._flush()

    def _flush(self) -> None:
        if self._batches or self._rows:
            self._write_shard(self._batches, self._rows)
        self._batches, self._rows, self._buf_steps, self._buf_bytes = [], [], 0, 0

    def _maybe_commit(self) -> None:
        if (self._pending or self._buf_bytes >= self.shard_bytes
                or time.monotonic() - self._last_commit >= self.commit_interval):
            self._flush()
            self._commit()

    # ------------------------------------------------------------------ shards and commits
    def _write_shard(self, batches: list[dict[str, Any]], rows: list[dict[str, Any]]) -> None:
        sid = self.manifest["next_shard"] + len(self._pending)
        name = shard_dir_name(sid)
        staging = self.root / "_staging" / name
        shutil.rmtree(staging, ignore_errors=True)
        staging.mkdir(parents=True)
        start = self.manifest["counts"]["steps"] + sum(p["steps"] for p in self._pending)
        n = sum(b["_n"] for b in batches)
        stats = self._empty_stats()

        cols: dict[str, Any] = {}
        for fld in self._step_schema:
            parts = [b[fld.name] for b in batches]
            if parts and isinstance(parts[0], np.ndarray):
                cols[fld.name] = pa.array(np.concatenate(parts), fld.type)
            else:
                cols[fld.name] = pa.concat_arrays(parts) if parts else pa.array([], fld.type)
        steps_table = pa.Table.from_pydict(cols, schema=self._step_schema)
        for f in self.columns:
            st.update_field_stats(stats["steps"][f.name], f, steps_table[f.name].combine_chunks())
        files = {"steps.parquet": self._parquet_bytes(steps_table)}

        ep_table = pa.Table.from_pylist(rows, schema=episode_schema())
        for k in EPISODE_LANGUAGE:
            st.update_field_stats(stats["episodes"][k], None, ep_table[k].combine_chunks())
        files["episodes.parquet"] = self._parquet_bytes(ep_table)
        for rel, data in files.items():
            write_bytes_durable(staging / rel, data)

        if self.dense and n:
            # no global offsets inside a shard's files but the tables': shards stay relocatable (absorb)
            write_group(staging / "arrays.zarr", {"steps": n})
            for f in self.dense:
                data = np.concatenate([b[f.name] for b in batches]) if len(batches) > 1 else batches[0][f.name]
                st.update_field_stats(stats["steps"][f.name], f, data)
                write_array(staging / "arrays.zarr" / f.name, data, _chunk_frames(f), self.compression_level,
                            {"kind": f.kind}, codec=self.codec)
            if self.codec == "lz4":
                self._need_version(LZ4_SINCE)
        atomic_write_json(staging / "stats.json", stats, compact=True)

        # Checksums of every file, then move the finished shard into place in one rename.
        checks = {}
        for p in sorted(staging.rglob("*")):
            if p.is_file():
                rel = p.relative_to(staging).as_posix()
                checks[f"{SHARDS}/{name}/{rel}"] = {"sha256": sha256_file(p), "bytes": p.stat().st_size}
        (self.root / SHARDS).mkdir(exist_ok=True)
        os.replace(staging, self.root / SHARDS / name)
        fsync_dir(self.root / SHARDS)
        self._pending.append({"id": sid, "start": start, "steps": n, "episodes": len(rows),
                              "files": checks, "stats": stats, "rows": rows})

    def _need_version(self, v: str) -> None:
        """The next commit records at least format version ``v`` (a 1.0 dataset that gets lz4
        shards becomes 1.1; the version never goes down)."""
        if version_tuple(v) > version_tuple(self._min_version):
            self._min_version = v

    def _parquet_bytes(self, table: pa.Table) -> bytes:
        sink = io.BytesIO()
        pq.write_table(table, sink, compression="zstd", compression_level=self.compression_level,
                       write_page_checksum=True, row_group_size=16384)
        return sink.getvalue()

    def _commit(self) -> None:
        if not self._pending and not self._done_sources:
            self._last_commit = time.monotonic()
            return
        m = json.loads(json.dumps(self.manifest))  # a copy: the old one stays valid if this fails
        counts = m["counts"]
        stats = self._stats
        for p in self._pending:
            m["shards"].append({"id": p["id"], "start": p["start"], "steps": p["steps"], "episodes": p["episodes"]})
            m["files"].update(p["files"])
            stats = _merge_stats(stats, p["stats"])
            counts["steps"] += p["steps"]
            counts["episodes"] += p["episodes"]
            for r in p["rows"]:
                for key, group in (("splits", r["split"]), ("sources", r["source"])):
                    c = counts[key].setdefault(group, {"episodes": 0, "steps": 0})
                    c["episodes"] += 1
                    c["steps"] += r["length"]
                if r["split"] not in m["splits"]:
                    m["splits"].append(r["split"])
        for s in self._done_sources:
            m["sources"][s["sha256"]] = {"path": s["path"], "converter": s["converter"],
                                         "converter_version": s["converter_version"], "licence": s["licence"],
                                         "episodes": s["episodes"], "steps": s["steps"], **s["info"]}
        m["next_shard"] += len(self._pending)
        if version_tuple(self._min_version) > version_tuple(m["format_version"]):
            m["format_version"] = self._min_version
        if self._episode is None and self._source is None:
            m["next_episode_id"] = self._next_episode_id
        else:  # committing the work before an open unit: the unit's ids are not taken yet
            m["next_episode_id"] = max([m["next_episode_id"]]
                                       + [r["episode_id"] + 1 for p in self._pending for r in p["rows"]])
        m["stats"] = {scope: {k: st.summarise(v) for k, v in d.items()} for scope, d in stats.items()}
        m["commit"] += 1
        m["updated_at"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        m["created_by"]["last_version"] = __version__
        atomic_write_json(self.root / MANIFEST, m)
        self.manifest, self._stats = m, stats
        self._pending, self._done_sources = [], []
        self._last_commit = time.monotonic()


def _arrow(v, typ: pa.DataType) -> pa.Array:
    """Step values -> Arrow: sequences (None is null), numpy arrays, or numpy masked arrays (masked is null)."""
    if isinstance(v, np.ma.MaskedArray):
        return pa.array(np.ma.getdata(v), typ, mask=np.ma.getmaskarray(v))
    if isinstance(v, pa.Array):
        return v.cast(typ)
    return pa.array(v, typ)


def _merge_stats(a: dict, b: dict) -> dict:
    return {scope: {k: st.merge_field_stats(a[scope][k], b[scope][k]) if k in b[scope] else a[scope][k]
                    for k in a[scope]} for scope in a}
