"""TrajectoryWriter: the only code that writes a dataset.

Durability model (docs/format.md, "Commits"): data goes into immutable shard directories; a shard
belongs to the dataset only once ``manifest.json`` lists it, and the manifest is replaced
atomically. Whatever happens to the process, a reader sees the last committed manifest and files
that match its checksums. Shards a dead writer left unlisted are removed when the next writer opens.

Units: an episode, or a source (a file being ingested) holding several episodes, is committed
whole or not at all, so a failed or interrupted source leaves nothing behind and is retried on resume.
Shards are written behind the caller (a thread of the writer's own) and committed when the next
unit ends; a commit lists a source only with every shard that holds its steps (docs/format.md).

``TrajectoryWriter`` is the facade; its parts live beside it: ``step_batch`` (checking and
converting incoming steps), ``shard_write`` (one shard's files), ``merge`` (absorbing worker
datasets), ``recovery`` (the writer lock, and cleaning up after a dead writer). What stays here
is the buffer of the open unit (marks, rollback), and the commits that list finished shards:
one state machine over the same few fields, which is why this file stays ~550 lines.
"""
from __future__ import annotations

import errno
import json
import os
import shutil
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from ..version import __version__
from . import merge
from . import statistics as st
from .chunk_codecs import CODECS, DEFAULT_CODEC
from .files import WriteFailed, WriterError, atomic_write_json, fsync_dir, is_write_error, read_json
from .manifest import MANIFEST, SHARDS, check_manifest, shard_dir_name
from .recovery import STAGING, WriterLock, load_stats, remove_empty_staging, remove_orphans, remove_skeleton
from .schema import (EPISODE_LANGUAGE, CODEC_SINCE, Episode, FieldSpec, Provenance, fields_version,
                     normalise_fields, split_problem, step_schema, version_tuple)
from .shard_write import write_shard
from .step_batch import step_batch

__all__ = ["CommitMark", "EpisodeHandle", "TrajectoryWriter", "WriterError"]


@dataclass
class CommitMark:
    """Where the writer's buffer stood when a unit (a source or an episode) began: what dropping
    the unit rolls back to. Counts of buffered batches, finished-episode rows, steps, bytes,
    flushed-but-uncommitted shards (``pending``) and finished sources, and the next episode id."""
    batches: int
    rows: int
    steps: int
    bytes: int
    pending: int
    episode_id: int
    sources: int


class EpisodeHandle:
    """Streams one episode's steps into the writer; memory stays bounded by the shard size."""

    def __init__(self, writer: TrajectoryWriter, episode_id: int, offset: int, header: dict[str, Any],
                 mark: CommitMark):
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

    ``shard_bytes``: a shard's size, about; ``commit_interval`` (seconds): after a unit ends, the
    buffer is flushed into a shard once this long has passed since the last commit, and that shard
    is committed when the next unit ends (or at ``commit()``/close); ``threads``: shards are written
    behind the caller, in a thread of the writer's own (``False``: in the caller's).
    """

    def __init__(self, path: str | os.PathLike, fields=None, name: str | None = None,
                 shard_bytes: int = 64 << 20, commit_interval: float = 60.0, compression_level: int = 3,
                 codec: str = DEFAULT_CODEC, threads: bool = True):
        self.set_codec(codec)
        # shards are written behind the caller and their files compressed and encoded in helper
        # threads; the files are the same either way. An attribute, so ingesters can set it on the
        # writers workers open.
        self.threads = bool(threads)
        self.root = Path(path)
        self.shard_bytes = int(shard_bytes)
        self.commit_interval = float(commit_interval)
        self.compression_level = compression_level
        self._made_root = not self.root.exists()  # a failed first run removes what it made
        self.root.mkdir(parents=True, exist_ok=True)
        self._created = False
        self._lock = WriterLock(self.root)
        self._lock.acquire()
        try:
            self._open(fields, name)
        except BaseException:
            self._lock.release()
            self._remove_made_root()
            raise
        self._last_commit = time.monotonic()
        self._reset_buffer()
        self._episode: EpisodeHandle | None = None
        self._source: dict[str, Any] | None = None
        # flushed shards not yet in the manifest, oldest first: each with the sources that are whole in it
        # and the shards before it, and whether a commit may end with it (``_flush``)
        self._pending: list[dict[str, Any]] = []
        self._writing: ThreadPoolExecutor | None = None  # writes shards while the caller goes on
        self.failed: OSError | None = None  # a shard that could not be written: nothing more is taken
        self._min_version = str(self.manifest["format_version"])
        self.closed = False

    def set_codec(self, codec: str) -> None:
        """The chunk codec of the dense arrays of shards written from now on (``chunk_codecs``):
        "blosc" (the default: Blosc around LZ4) decodes fastest (decoding limits the training
        loader), "zstd" stores ~2.3x smaller; both are Zarr v3 core codecs. "lz4" writes format
        1.1's numcodecs.lz4 chunks, which other Zarr implementations do not read (kept for tests of
        old data). Shards of one dataset may differ (resume, absorb); readers decide per array. A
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
            self._stats = load_stats(self.root, m, have)
        else:
            if fields is None:
                raise WriterError(f"{self.root}: no dataset here yet; pass fields= to create one")
            self.fields = normalise_fields(fields)
            now = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
            self.manifest = {
                "format": "ldd-trajectories", "format_version": fields_version(self.fields),
                "name": name or self.root.name, "created_by": {"tool": "ldd", "version": __version__},
                "created_at": now, "updated_at": now, "commit": 0,
                "fields": [f.to_json() for f in self.fields], "splits": [],
                "counts": {"episodes": 0, "steps": 0, "splits": {}, "sources": {}},
                "next_episode_id": 0, "next_shard": 0, "shards": [], "files": {}, "stats": {}, "sources": {},
            }
            self._stats = st.empty_dataset_stats(self.fields)
            self.manifest["stats"] = st.summarise_dataset_stats(self._stats)
            atomic_write_json(mpath, self.manifest)  # an empty dataset is a dataset (unless it fails)
            self._created = True
        self.spec = {f.name: f for f in self.fields}
        self.dense = [f for f in self.fields if f.dense]
        self.columns = [f for f in self.fields if not f.dense]
        self._step_schema = step_schema(self.fields)
        remove_orphans(self.root, self.manifest)

    # ------------------------------------------------------------------ public API
    @property
    def num_steps(self) -> int:
        """Steps written so far, committed or not."""
        return (self.manifest["counts"]["steps"] + sum(p["steps"] for p in self._pending)
                + self._buf_steps)

    def has_source(self, sha256: str) -> bool:
        """True when a source with this content hash is in the dataset, committed or about to be
        (resume skips it)."""
        return (sha256 in self.manifest["sources"] or any(s["sha256"] == sha256 for s in self._done_sources)
                or any(s["sha256"] == sha256 for p in self._pending for s in p["sources"]))

    @contextmanager
    def source(self, sha256: str, path: str | None = None, converter: str | None = None,
               converter_version: str | None = None, licence: str | None = None,
               **info) -> Iterator[dict[str, Any]]:
        """Everything added inside is one unit: committed together after the block, dropped on error."""
        if self._source is not None or self._episode is not None:
            raise WriterError("sources cannot nest, nor open inside an episode")
        if self.failed is not None:
            raise self.failed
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
        if self.failed is not None:
            raise self.failed
        if (problem := split_problem(split)) is not None:
            raise WriterError(problem)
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
        if self.failed is not None:
            raise self.failed
        self._flush()
        self._commit()

    def absorb(self, *others: str | os.PathLike, remove: bool = False) -> dict[str, int]:
        """Add every committed shard of the datasets at ``others`` (same fields) in one commit;
        returns the counts added (episodes, steps, shards, sources). This is how parallel ingest
        merges its workers' datasets; see ``merge.absorb``."""
        return merge.absorb(self, others, remove)

    def close(self, failed: bool = False) -> None:
        """Commit what is finished and release the dataset. ``failed`` (the ``with`` block raised):
        a dataset this writer created and never committed is removed, not left as an empty skeleton
        (a clean close keeps an empty dataset: an empty dataset is a dataset)."""
        if self.closed:
            return
        skeleton = committed = False
        try:
            if self._episode is not None:
                self._episode.abort()
            self.commit()
            committed = True
        finally:
            if self._writing is not None:  # no shard is still being written when the lock goes
                self._writing.shutdown(wait=True)
                self._writing = None
            if not committed:  # the shards no manifest will list go now, not at the next open
                for p in self._pending:
                    self._drop_shard(p)
                shutil.rmtree(self.root / STAGING, ignore_errors=True)
            skeleton = (failed or not committed) and self._created and self.manifest["commit"] == 0
            if skeleton:
                remove_skeleton(self.root)
            self._lock.release()
            self.closed = True
        if skeleton:
            self._remove_made_root()

    def _remove_made_root(self) -> None:
        if self._made_root:
            try:
                self.root.rmdir()  # only when nothing else was put there
            except OSError:
                pass

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None and self._episode is not None:
            self._episode.abort()
        self.close(failed=exc_type is not None)

    # ------------------------------------------------------------------ buffering
    def _reset_buffer(self) -> None:
        self._batches: list[dict[str, Any]] = []
        self._buf_steps = 0
        self._buf_bytes = 0
        self._rows: list[dict[str, Any]] = []  # finished episodes whose rows are not yet flushed
        self._done_sources: list[dict[str, Any]] = []
        self._next_episode_id = self.manifest["next_episode_id"]

    def _mark(self) -> CommitMark:
        return CommitMark(batches=len(self._batches), rows=len(self._rows), steps=self._buf_steps,
                          bytes=self._buf_bytes, pending=len(self._pending),
                          episode_id=self._next_episode_id, sources=len(self._done_sources))

    def _append(self, h: EpisodeHandle, steps: dict[str, Any]) -> None:
        batch = step_batch(steps, h.episode_id, h.length, self.fields)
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
        elif len(self._pending) > h._mark.pending:
            # Part of the episode is in a shard that also holds earlier episodes of this source.
            raise WriterError(f"episode {h.episode_id} spans a flushed shard; abort the whole source")
        else:
            self._truncate(h._mark)

    def _truncate(self, mark: CommitMark) -> None:
        del self._batches[mark.batches:]
        del self._rows[mark.rows:]
        del self._done_sources[mark.sources:]
        self._buf_steps, self._buf_bytes = mark.steps, mark.bytes
        self._next_episode_id = mark.episode_id

    def _rollback(self, mark: CommitMark) -> None:
        """Drop the open unit: its buffered steps and any shards it flushed (never committed)."""
        for p in self._pending[mark.pending:]:
            self._settle(p, quiet=True)  # its write has ended (a failed one is dropped all the same)
            self._drop_shard(p)
        if len(self._pending) > mark.pending:
            # Shards flushed inside the unit started from an empty buffer (see _flush_for_space).
            del self._pending[mark.pending:]
            self._batches, self._rows, self._buf_steps, self._buf_bytes = [], [], 0, 0
            del self._done_sources[mark.sources:]
            self._next_episode_id = mark.episode_id
        else:
            self._truncate(mark)

    def _flush_for_space(self) -> None:
        unit = self._source or (self._episode and {"mark": self._episode._mark})
        mark = unit["mark"] if unit else None
        if mark and len(self._pending) == mark.pending and mark.batches > 0:
            # The finished work before the unit goes into a shard of its own, which ends a group: so
            # the unit's shards hold only the unit (its rollback drops them, never that one).
            head, tail = self._batches[:mark.batches], self._batches[mark.batches:]
            rows, later_rows = self._rows[:mark.rows], self._rows[mark.rows:]
            srcs, later_srcs = self._done_sources[:mark.sources], self._done_sources[mark.sources:]
            self._write_shard(head, rows, srcs, ends_group=True)
            self._batches, self._rows, self._done_sources = tail, later_rows, later_srcs
            self._buf_steps = sum(b["_n"] for b in tail)
            self._buf_bytes = sum(b["_bytes"] for b in tail)
            # Marks of the open unit now refer to an empty buffer start.
            head_steps = sum(b["_n"] for b in head)
            head_bytes = sum(b["_bytes"] for b in head)
            for m in filter(None, [self._source and self._source["mark"],
                                   self._episode and self._episode._mark]):
                m.batches -= len(head)
                m.rows -= len(rows)
                m.steps -= head_steps
                m.bytes -= head_bytes
                m.pending = len(self._pending)
                m.sources -= len(srcs)
        self._flush()

    def _flush(self) -> None:
        """The buffer into a shard, written in the writer's thread. Flushed with no unit open, the
        shard ends a group: every source finished so far is whole in it and the shards before it,
        so a commit may list them all; a unit's own shards (flushed for space) end none, since the
        rest of the unit is still to come."""
        closed = self._source is None and self._episode is None
        if self._batches or self._rows:
            srcs = self._done_sources if closed else []
            self._write_shard(self._batches, self._rows, srcs, ends_group=closed)
            if closed:
                self._done_sources = []
        elif closed and self._pending and not self._pending[-1]["ends_group"]:
            self._pending[-1]["ends_group"] = True  # the unit ended just where its last shard did
            self._pending[-1]["sources"] += self._done_sources
            self._done_sources = []
        self._batches, self._rows, self._buf_steps, self._buf_bytes = [], [], 0, 0

    def _maybe_commit(self) -> None:
        """After a unit ends. The shards flushed before it are committed, up to the last that ends
        a group: the writer's thread wrote them while the unit was converted, so this rarely waits.
        The buffer becomes a shard when it is full, when the commit interval has passed, or when the
        unit flushed shards of its own (they and the rest of it are committed together, next time)."""
        before = len(self._pending)
        if ((self._pending and not self._pending[-1]["ends_group"]) or self._buf_bytes >= self.shard_bytes
                or time.monotonic() - self._last_commit >= self.commit_interval):
            self._flush()
        upto = max((i + 1 for i, p in enumerate(self._pending[:before]) if p["ends_group"]), default=0)
        if upto or (self._done_sources and not self._batches and not self._rows):
            self._commit(upto)

    # ------------------------------------------------------------------ shards and commits
    def _write_shard(self, batches: list[dict[str, Any]], rows: list[dict[str, Any]],
                     sources: list[dict[str, Any]], ends_group: bool) -> None:
        """Shard ``batches``/``rows`` as the next pending one, written in the writer's thread (here
        without ``threads``); ``sources``: those it completes (see ``_flush``)."""
        sid = self.manifest["next_shard"] + len(self._pending)
        start = self.manifest["counts"]["steps"] + sum(p["steps"] for p in self._pending)
        n = sum(b["_n"] for b in batches)
        args = (self.root, sid, start, batches, rows, self.fields, self._step_schema, self.codec,
                self.compression_level, self.threads)
        rec = {"id": sid, "start": start, "steps": n, "episodes": len(rows), "rows": rows,
               "sources": list(sources), "ends_group": ends_group}
        if self.threads:
            if self._writing is None:
                self._writing = ThreadPoolExecutor(1, thread_name_prefix="ldd-writer")
            if self._pending and "job" in self._pending[-1]:
                self._pending[-1]["job"].exception()  # one shard at a time: memory stays bounded
            rec["job"] = self._writing.submit(write_shard, *args)
        else:
            done = write_shard(*args)
            rec["files"], rec["stats"] = done["files"], done["stats"]
        if self.dense and n and self.codec in CODEC_SINCE:
            self._need_version(CODEC_SINCE[self.codec])
        self._pending.append(rec)

    def _settle(self, p: dict[str, Any], quiet: bool = False) -> None:
        """Wait for pending shard ``p`` to be written; its files and statistics then join it. A
        failed write becomes ``self.failed`` (a full or read-only disk's own OSError, else
        WriteFailed), raised here and by every later unit and commit (``quiet``: nothing raised, for
        a shard being dropped anyway)."""
        job = p.get("job")
        if job is None:
            return
        if quiet:
            job.exception()
            return
        try:
            done = job.result()
        except Exception as e:
            if self.failed is None:
                self.failed = e if is_write_error(e) else WriteFailed(
                    errno.EIO, f"writing shard {p['id']} failed ({e}); nothing after the last commit "
                    "is kept", str(self.root))
            raise self.failed from None if self.failed is e else e
        del p["job"]
        p["files"], p["stats"] = done["files"], done["stats"]

    def _drop_shard(self, p: dict[str, Any]) -> None:
        """Remove pending shard ``p``'s folder (its write has ended)."""
        shutil.rmtree(self.root / SHARDS / shard_dir_name(p["id"]), ignore_errors=True)

    def _need_version(self, v: str) -> None:
        """The next commit records at least format version ``v`` (a 1.0 dataset that gets lz4
        shards becomes 1.1; the version never goes down)."""
        if version_tuple(v) > version_tuple(self._min_version):
            self._min_version = v

    def _commit(self, upto: int | None = None) -> None:
        """List the first ``upto`` pending shards (all by default; the last of them ends a group) and
        the sources they complete in a new manifest, replaced atomically; and the finished sources
        with nothing in the buffer (none of their steps anywhere else)."""
        shards = self._pending if upto is None else self._pending[:upto]
        for p in shards:
            self._settle(p)
        idle = not self._batches and not self._rows
        sources = [s for p in shards for s in p["sources"]] + (self._done_sources if idle else [])
        if not shards and not sources:
            if not self._pending:
                remove_empty_staging(self.root)  # a rollback may have dropped the shards staged there
            self._last_commit = time.monotonic()
            return
        m = json.loads(json.dumps(self.manifest))  # a copy: the old one stays valid if this fails
        counts = m["counts"]
        stats = self._stats
        for p in shards:
            m["shards"].append({"id": p["id"], "start": p["start"], "steps": p["steps"],
                                "episodes": p["episodes"]})
            m["files"].update(p["files"])
            stats = st.merge_dataset_stats(stats, p["stats"])
            counts["steps"] += p["steps"]
            counts["episodes"] += p["episodes"]
            for r in p["rows"]:
                for key, group in (("splits", r["split"]), ("sources", r["source"])):
                    c = counts[key].setdefault(group, {"episodes": 0, "steps": 0})
                    c["episodes"] += 1
                    c["steps"] += r["length"]
                if r["split"] not in m["splits"]:
                    m["splits"].append(r["split"])
        for s in sources:
            m["sources"][s["sha256"]] = {"path": s["path"], "converter": s["converter"],
                                         "converter_version": s["converter_version"], "licence": s["licence"],
                                         "episodes": s["episodes"], "steps": s["steps"], **s["info"]}
        m["next_shard"] += len(shards)
        if version_tuple(self._min_version) > version_tuple(m["format_version"]):
            m["format_version"] = self._min_version
        rest = self._pending[len(shards):]
        if idle and not rest and self._episode is None and self._source is None:
            m["next_episode_id"] = self._next_episode_id
        else:  # work after these shards is not committed yet: its ids are not taken
            m["next_episode_id"] = max([m["next_episode_id"]]
                                       + [r["episode_id"] + 1 for p in shards for r in p["rows"]])
        m["stats"] = st.summarise_dataset_stats(stats)
        m["commit"] += 1
        m["updated_at"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        m["created_by"]["last_version"] = __version__
        if shards:  # the renames that put the new shards in place, before the manifest lists them
            fsync_dir(self.root / SHARDS)
        atomic_write_json(self.root / MANIFEST, m)
        if not rest:  # a shard still being written is staged there
            remove_empty_staging(self.root)
        self.manifest, self._stats = m, stats
        self._pending = rest
        if idle:
            self._done_sources = []
        self._last_commit = time.monotonic()
