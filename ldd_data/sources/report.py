"""What one ingest run did: the report every ingest command writes and the CLI prints.

Every ingester (ttyrec recordings, Touchdown routes, ALFWorld files, environment rollouts) gives
one entry per input it was handed (``source``, ``status`` ok / skipped (already in) / failed /
ignored, ``error`` when failed, ``reason`` when ignored, ``warnings`` when it went in with
something odd, and what it wrote: ``steps`` or ``frames``) and collects problems that belong to no
single input (a path that is not there, a worker that died). Every file under the given paths that
looks like an input gets an entry: an FIFO, a symlink leading out of the tree, a blacklisted game
are ``ignored`` with the reason, never dropped silently. :class:`IngestReport` counts them
the same way for all, writes ``<dataset>/ingest-report.json`` (``{"sources", "problems",
"summary"}``) and makes the one line the CLI prints.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..format.files import DatasetError, atomic_write_json, is_write_error, read_json
from ..format.manifest import MANIFEST
from ..format.recovery import WriterLock, remove_orphans

__all__ = ["REPORT", "IngestReport", "is_write_error", "stopped"]

REPORT = "ingest-report.json"
STATUSES = ("ok", "skipped", "failed", "ignored")
HISTORY = 20  # earlier runs a report keeps
# why a recording's count differs from the steps `ldd-data record` printed: a frame is one record of
# terminal output, and a game step can write several (a --More--, a menu) or none
AMOUNT_NOTE = {"frames": " (terminal-output records; a game step may print several)"}


@dataclass
class IngestReport:
    """The entries and problems of one ingest run, and the summary counted from them."""

    found: dict[str, int]
    """What the run was given, counted in its own units, first in the summary: ``{"games": 7}``,
    ``{"files": 2, "routes": 9}``."""
    amount: str = "steps"
    """The per-entry quantity summed into the summary (``steps``, or ``frames`` for recordings)."""
    sources: list[dict[str, Any]] = field(default_factory=list)
    """One entry per input, in the order they were done."""
    problems: list[str] = field(default_factory=list)
    """What went wrong outside any one input; a run with problems exits 1."""
    seconds: float = 0.0
    """Wall time of the run."""
    details: dict[str, Any] = field(default_factory=dict)
    """Source-specific summary entries, after the common ones (workers, engine, graph, ...)."""
    shown: tuple[str, ...] = ()
    """Keys of ``details`` that the printed line shows too (rollouts: the win rate)."""
    empty: list[str] = field(default_factory=list)
    """Input directories in which nothing to ingest was found."""
    allow_empty: bool = False
    """Whether an empty input directory is only a warning (else the run exits 1 too)."""

    def count(self, status: str) -> int:
        """Entries with ``status`` (ok, skipped, failed, ignored)."""
        return sum(e["status"] == status for e in self.sources)

    @property
    def total(self) -> int:
        """``amount`` summed over the entries."""
        return sum(e.get(self.amount, 0) for e in self.sources)

    @property
    def any_failed(self) -> bool:
        """Whether any input failed, the run had a problem or an input directory held nothing (and
        that was not allowed): the CLI then exits 1."""
        return bool(self.count("failed") or self.problems or (self.empty and not self.allow_empty))

    def warnings(self) -> list[str]:
        """What went in but looked wrong (entries' ``warnings``), and the empty input directories."""
        return [w for e in self.sources for w in e.get("warnings", ())] + [
            f"{d}: nothing to ingest found there"
            + ("" if self.allow_empty else " (give --allow-empty if that is expected)") for d in self.empty]

    def summary(self) -> dict[str, Any]:
        return {**self.found, **{s: self.count(s) for s in STATUSES}, "warnings": len(self.warnings()),
                self.amount: self.total,
                "seconds": round(self.seconds, 3), **self.details}

    def to_dict(self) -> dict[str, Any]:
        """The JSON of ``ingest-report.json``."""
        return {"sources": self.sources, "problems": self.problems, "warnings": self.warnings(),
                "summary": self.summary()}

    def __getitem__(self, key: str) -> Any:
        """The JSON view, as ``ingest-report.json`` reads back: ``report["summary"]["ok"]``."""
        return self.to_dict()[key]

    def write(self, out: str | os.PathLike) -> IngestReport:
        """Write ``out/ingest-report.json`` atomically; returns the report. This run's entries are at
        the top; earlier runs' summaries, problems and the entries they did not skip stay under
        ``history`` (oldest first, the last ``HISTORY`` runs), so a rerun that skips everything does
        not erase what the first run did."""
        path = Path(out) / REPORT
        atomic_write_json(path, {**self.to_dict(), "history": earlier_runs(path)})
        return self

    def failures(self) -> list[str]:
        """The error of every failed entry."""
        return [e["error"] for e in self.sources if e["status"] == "failed"]

    def ignored(self) -> list[str]:
        """``source: reason`` of every ignored entry."""
        return [f"{e['source']}: {e['reason']}" for e in self.sources if e["status"] == "ignored"]

    def headline(self, out: str | os.PathLike) -> str:
        """One line: what was found, what became of it, how much was written and how fast."""
        found = ", ".join(f"{n} {unit}" for unit, n in self.found.items())
        rate = self.total / self.seconds if self.seconds else 0.0
        n = self.count("ignored")
        ignored = f", {n} ignored" if n else ""
        shown = "".join(f", {k.replace('_', ' ')} {_show(self.details.get(k))}" for k in self.shown)
        return (f"{out}: {found}: {self.count('ok')} ingested, {self.count('skipped')} already in, "
                f"{self.count('failed')} failed{ignored}; {self.total} {self.amount}"
                f"{AMOUNT_NOTE.get(self.amount, '')} in {self.seconds:.1f} s ({rate:,.0f} {self.amount}/s)"
                f"{shown}; report: {Path(out) / REPORT}")


def earlier_runs(path: Path) -> list[dict[str, Any]]:
    """The ``history`` a new report keeps from the one at ``path``: its own history plus that run
    (without its skipped entries, which say nothing new). An unreadable old report starts afresh."""
    try:
        old = read_json(path) if path.exists() else None
    except (DatasetError, OSError):
        old = None
    if not isinstance(old, dict) or "summary" not in old:
        return []
    run = {"summary": old["summary"], "problems": old.get("problems", []),
           "sources": [e for e in old.get("sources", []) if e.get("status") != "skipped"]}
    return [*old.get("history", []), run][-HISTORY:]


def stopped(out: str | os.PathLike, report: IngestReport, error: Exception) -> Exception:
    """What an ingester does when writing fails (disk full, read-only, quota): shards staged but not
    committed are removed (they would go on filling the disk), the report of what was done so far is
    written if it can be, and the error is returned for the caller to raise (the CLI prints it). The
    committed part of the dataset stays as it was; a rerun goes on from there. ``error``: an OSError,
    or the error a parallel run ended with (a worker's)."""
    out = Path(out)
    if isinstance(error, OSError):  # (a parallel run lists its workers' errors in the problems itself)
        report.problems.append(f"{error.filename or out}: {error.strerror or error}: the run stopped; "
                               "what was committed before is kept, run again to go on")
    lock = WriterLock(out)
    try:
        lock.acquire()
    except (DatasetError, OSError):
        return error  # someone else writes there now: theirs to clean
    try:
        manifest = read_json(out / MANIFEST) if (out / MANIFEST).exists() else {"shards": []}
        remove_orphans(out, manifest)
    except (DatasetError, OSError):
        pass
    finally:
        lock.release()
    try:
        report.write(out)
    except OSError:
        pass  # the disk may still be full: the Error line says what happened
    return error


def _show(v: Any) -> str:
    if v is None:
        return "-"
    return f"{v:.3f}" if isinstance(v, float) else str(v)
