"""`ldd-data ingest alfworld`: find ALFRED files and ALFWorld traces, write them, report, resume.

Each ``traj_data.json`` and each trace line is one source and one episode, keyed by the sha256 of
its bytes, so a rerun skips what is in and a changed file is new. A source that cannot be read or
converted is reported (path and reason) in ``ingest-report.json`` and leaves nothing behind; the
others go on.
"""
from __future__ import annotations

import hashlib
import os
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ...format.writer import TrajectoryWriter
from ..report import IngestReport, is_write_error, stopped
from . import alfred, traces
from .fields import FIELDS

TRAJ_NAME = "traj_data.json"
TRACE_SUFFIX = ".jsonl"


def discover(root_or_files, follow_symlinks: bool = False) -> tuple[list[tuple[str, Path, str]], list[str]]:
    """[(kind, path, path as reported)] in a stable order, and problems (paths that are not there).

    Directories are searched for ``traj_data.json`` (ALFRED) and ``*.jsonl`` (traces); a file given
    by name is a trace when it ends in ``.jsonl``, else a traj_data.json.
    """
    found = find_inputs(root_or_files, follow_symlinks)
    return found.files, found.problems


@dataclass
class Inputs:
    files: list[tuple[str, Path, str]] = field(default_factory=list)
    ignored: list[dict[str, Any]] = field(default_factory=list)
    """Report entries of input-named paths that are not read (FIFOs, symlinks out of a folder), with why."""
    problems: list[str] = field(default_factory=list)
    empty: list[str] = field(default_factory=list)
    """Folders given in which no input was found."""


def _kind(p: Path) -> str:
    return "trace" if p.name.endswith(TRACE_SUFFIX) else "alfred"


def find_inputs(root_or_files, follow_symlinks: bool = False) -> Inputs:
    """The files to ingest under the given folders and files; input-named paths that are not plain
    files, or symlinks leading out of their folder (unless ``follow_symlinks``), are ignored with why."""
    if isinstance(root_or_files, (str, os.PathLike)):
        root_or_files = [root_or_files]
    out = Inputs()
    seen: set[Path] = set()

    def ignore(p, reason):
        out.ignored.append({"source": str(p), "kind": _kind(p), "status": "ignored", "steps": 0,
                            "reason": reason})

    for given in map(Path, root_or_files):
        if given.is_dir():
            top, before = given.resolve(), len(out.files)
            for p in sorted(given.rglob("*")):
                if not (p.name == TRAJ_NAME or p.name.endswith(TRACE_SUFFIX)) or p.is_dir():
                    continue
                if p.is_symlink() and not p.resolve().is_relative_to(top) and not follow_symlinks:
                    ignore(p, f"symlink out of {given} ({p.resolve()}): not followed "
                              "(give --follow-symlinks)")
                elif not p.is_file():
                    ignore(p, "broken symlink" if p.is_symlink() and not p.exists() else "not a regular file")
                elif p.resolve() not in seen:
                    seen.add(p.resolve())
                    out.files.append((_kind(p), p, p.relative_to(given).as_posix()))
            if len(out.files) == before:
                out.empty.append(str(given))
        elif given.is_file():
            if given.resolve() not in seen:
                seen.add(given.resolve())
                out.files.append((_kind(given), given, str(given)))
        elif given.exists():
            ignore(given, "not a regular file")
        else:
            out.problems.append(f"{given}: no such file or directory")
    return out


def _trace_lines(path: Path) -> Iterator[tuple[int, bytes]]:
    with open(path, "rb") as f:
        for n, raw in enumerate(f, 1):
            line = raw.rstrip(b"\r\n")
            if line.strip():
                yield n, line


def _write(w: TrajectoryWriter, key: str, rel: str, episode, converter: str, licence: str,
           entry: dict[str, Any]) -> dict[str, Any]:
    with w.source(key, path=rel, converter=converter, converter_version="1", licence=licence):
        w.add_episode(episode)
    n = len(episode.steps["action"])
    return {**entry, "status": "ok", "split": episode.split, "steps": n}


def _convert(w: TrajectoryWriter, kind: str, data: bytes, rel: str, split: str | None,
             action_free: bool, path_parts: tuple[str, ...]) -> dict[str, Any]:
    key = hashlib.sha256(data).hexdigest()
    entry: dict[str, Any] = {"source": rel, "kind": kind, "sha256": key, "steps": 0}
    if w.has_source(key):
        return {**entry, "status": "skipped"}
    try:
        if kind == "alfred":
            sp = split or alfred.split_of(path_parts)
            entry["split_from"] = "option" if split else ("folder" if sp else "default")
            ep = alfred.to_episode(data, sp or "train", action_free)
            return _write(w, key, rel, ep, alfred.CONVERTER, alfred.LICENCE, entry)
        ep = traces.to_episode(data, split, action_free)
        return _write(w, key, rel, ep, traces.CONVERTER, traces.LICENCE, entry)
    except (alfred.AlfredError, traces.TraceError) as e:
        reason = str(e)
    except Exception as e:  # noqa: BLE001 - a writer or schema refusal: this source only
        if is_write_error(e):
            raise  # the disk is full (or read-only): no later file would fare better
        reason = f"{type(e).__name__}: {e}"
    return {**entry, "status": "failed", "error": f"{rel}: {reason}", "reason": reason}


def ingest_alfworld(root_or_files: str | os.PathLike | Iterable[str | os.PathLike], out: str | os.PathLike,
                    split: str | None = None, action_free: bool = False, progress: bool = True,
                    codec: str = "blosc", allow_empty: bool = False,
                    follow_symlinks: bool = False) -> IngestReport:
    """Ingest ALFRED ``traj_data.json`` trees and ALFWorld ``.jsonl`` traces into dataset ``out``.

    ``split``: override the split (default: ALFRED's split folder, a trace's ``split`` key, else
    ``train``). ``action_free``: store no actions (the PDDL plan stays in the episode metadata).
    ``codec``: of the dense arrays' chunks, "blosc" or "zstd". Returns the report, also written to
    ``out/ingest-report.json``. A folder with nothing to ingest is a warning, and fails the run
    unless ``allow_empty``; ``follow_symlinks``: follow symlinks that lead out of a folder given.
    """
    from tqdm import tqdm

    out = Path(out)
    t0 = time.perf_counter()
    found = find_inputs(root_or_files, follow_symlinks)
    files, problems = found.files, found.problems
    out.mkdir(parents=True, exist_ok=True)
    entries: list[dict[str, Any]] = list(found.ignored)
    bar = tqdm(total=len(files), desc="ingest alfworld", unit="file", disable=not progress)

    def make_report() -> IngestReport:
        ok = [e for e in entries if e["status"] == "ok"]
        return IngestReport({"files": len(files), "sources": len(entries)}, "steps", entries, problems,
                            time.perf_counter() - t0,
                            {"episodes": len(ok), "alfred": sum(e["kind"] == "alfred" for e in ok),
                             "traces": sum(e["kind"] == "trace" for e in ok),
                             "action_free": bool(action_free)},
                            empty=found.empty, allow_empty=allow_empty)

    try:
        with TrajectoryWriter(out, fields=FIELDS, name=out.name, codec=codec) as w:
            for kind, path, rel in files:
                try:
                    if kind == "alfred":
                        entries.append(_convert(w, kind, path.read_bytes(), rel, split, action_free,
                                                path.resolve().parts))
                    else:
                        for n, line in _trace_lines(path):
                            entries.append(_convert(w, kind, line, f"{rel}:{n}", split, action_free, ()))
                except OSError as e:
                    if is_write_error(e):
                        raise
                    reason = f"unreadable ({e.strerror or e})"
                    entries.append({"source": rel, "kind": kind, "status": "failed", "steps": 0,
                                    "error": f"{rel}: {reason}", "reason": reason})
                bar.update(1)
                bar.set_postfix(ok=sum(e["status"] == "ok" for e in entries),
                                failed=sum(e["status"] == "failed" for e in entries))
    except OSError as e:  # disk full, read-only: nothing staged is left behind, the report says so
        raise stopped(out, make_report(), e) from None
    finally:
        bar.close()
    return make_report().write(out)
