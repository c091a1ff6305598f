"""Merging datasets: how parallel ingest joins what its workers wrote (``TrajectoryWriter.absorb``).

Each worker writes a dataset of its own; one writer then takes in all their committed shards in
one commit. Split from the writer because it is a second way in (whole shards, renumbered)
beside appending steps. It works on the writer's buffer and pending shards, so the functions take
the writer and use its internals: this module is part of the writer, not a client of it.
"""
from __future__ import annotations

import os
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from .files import WriterError, checksum, read_json, write_bytes_durable
from .manifest import MANIFEST, SHARDS, check_manifest, shard_dir_name
from .recovery import STAGING
from .schema import FieldSpec, normalise_fields
from .shard_write import parquet_bytes

# ``w`` below is the TrajectoryWriter (typed Any: the writer imports this module, not the reverse)


def absorb(w: Any, others: Sequence[str | os.PathLike], remove: bool = False) -> dict[str, int]:
    """Add every committed shard of the datasets at ``others`` (same fields) to ``w`` in one commit.

    This is how parallel ingest merges: each worker writes its own dataset, then one process
    absorbs them all (one manifest merge). Arrays are hard-linked (copied across file systems);
    the small Parquet tables are rewritten with this dataset's episode ids and offsets. The
    others stay valid until the commit (nothing is kept if one of them is unusable); with
    ``remove=True`` they are deleted afterwards.
    """
    w.commit()
    mark = w._mark()
    total = {"episodes": 0, "steps": 0, "shards": 0, "sources": 0}
    try:
        for other in others:
            m = _absorb_one(w, Path(other))
            total["episodes"] += m["counts"]["episodes"]
            total["steps"] += m["counts"]["steps"]
            total["shards"] += len(m["shards"])
            total["sources"] += len(m["sources"])
    except BaseException:
        w._rollback(mark)
        raise
    w._commit()
    if remove:
        for other in others:
            shutil.rmtree(other, ignore_errors=True)
    return total


def _absorb_one(w: Any, src: Path) -> dict[str, Any]:
    m = read_json(src / MANIFEST)
    problems = check_manifest(m)
    if problems:
        raise WriterError(f"{src / MANIFEST}: " + "; ".join(problems))
    if normalise_fields(FieldSpec.from_json(f) for f in m["fields"]) != w.fields:
        raise WriterError(f"{src}: its fields differ from {w.root}'s; cannot absorb")
    dup = [k for k in m["sources"] if w.has_source(k)]
    if dup:
        raise WriterError(f"{src}: {len(dup)} sources are already in {w.root} "
                          f"(e.g. {m['sources'][dup[0]].get('path') or dup[0]})")
    id_base = w._next_episode_id
    step_base = w.manifest["counts"]["steps"] + sum(p["steps"] for p in w._pending)
    if m["shards"]:
        w._need_version(str(m["format_version"]))  # its shards may hold lz4 arrays
    for sh in m["shards"]:
        _absorb_shard(w, src, m, sh, id_base, step_base)
    w._next_episode_id = id_base + m["next_episode_id"]
    # its sources are whole in its shards: they commit with the last of them (with nothing, when it has none)
    into = w._pending[-1]["sources"] if m["shards"] else w._done_sources
    for sha, info in m["sources"].items():
        info = dict(info)
        into.append({"sha256": sha, "path": info.pop("path", None),
                     "converter": info.pop("converter", None),
                     "converter_version": info.pop("converter_version", None),
                     "licence": info.pop("licence", None), "episodes": info.pop("episodes", 0),
                     "steps": info.pop("steps", 0), "info": info})
    return m


def _absorb_shard(w: Any, src: Path, m: dict, sh: dict, id_base: int, step_base: int) -> None:
    sid = w.manifest["next_shard"] + len(w._pending)
    name = shard_dir_name(sid)
    old = src / SHARDS / shard_dir_name(sh["id"])
    staging = w.root / STAGING / name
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
    start = w.manifest["counts"]["steps"] + sum(p["steps"] for p in w._pending)
    try:
        steps = pq.read_table(old / "steps.parquet", page_checksum_verification=True)
        eps = pq.read_table(old / "episodes.parquet", page_checksum_verification=True)
    except (OSError, pa.ArrowException) as e:
        raise WriterError(f"{old}: unreadable shard table ({e})") from None
    steps = steps.set_column(0, steps.schema.field(0), pc.add(steps["episode_id"], id_base))
    eps = eps.set_column(0, eps.schema.field(0), pc.add(eps["episode_id"], id_base))
    i = eps.schema.get_field_index("offset")
    eps = eps.set_column(i, eps.schema.field(i), pc.add(eps["offset"], step_base))
    for rel, table in (("steps.parquet", steps), ("episodes.parquet", eps)):
        data = parquet_bytes(table, w.compression_level)
        write_bytes_durable(staging / rel, data)
        checks[f"{SHARDS}/{name}/{rel}"] = checksum(data)
    stats = read_json(staging / "stats.json")
    (w.root / SHARDS).mkdir(exist_ok=True)
    os.replace(staging, w.root / SHARDS / name)   # made durable by the commit's one fsync of shards/
    rows = eps.select(["episode_id", "split", "source", "length"]).to_pylist()
    w._pending.append({"id": sid, "start": start, "steps": sh["steps"], "episodes": len(rows),
                       "files": checks, "stats": stats, "rows": rows, "sources": [], "ends_group": True})
