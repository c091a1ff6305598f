"""Ingest NetHack screen recordings (ttyrec) into a dataset: discovery, workers, the report.

``layout`` finds the games (a game's ordered part files and its xlogfile row), ``convert`` turns
one game into one episode (one source, keyed by its files' sha256s, so a rerun skips games
already in), and this module runs them over workers and writes ``ingest-report.json``. A game that
fails to decode leaves nothing behind and is reported; the others go on.

Parallel runs (``workers > 1`` or the Ray engine) give each worker its own dataset directory under
``<out>/_workers/`` and absorb them all into ``out`` at the end (one manifest merge); an
interrupted run's worker directories are absorbed first when the command is run again.
"""
from __future__ import annotations

import functools
import itertools
import os
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from tqdm import tqdm

from ... import parallel
from ...format.files import WriterError, read_json
from ...format.writer import TrajectoryWriter
from ..report import REPORT, IngestReport, stopped
from ..tty import COLS, ROWS
from ..ttyrec import TtyrecError, container, scan_geometry
from .convert import STEPS, convert_game
from .layout import GameFiles, Inputs, find_inputs
from .screen import nethack_tty_fields

__all__ = ["REPORT", "SCREENS", "ingest_ttyrec", "native_size"]

SCREENS = ("24x80", "native")


def native_size(games: list[GameFiles], out: Path) -> tuple[int, int]:
    """(rows, cols) of native screens for ``games``: the largest terminal any of their parts needs
    (a scan of each part), never below 24x80; a dataset at ``out`` with native screens keeps its
    size, which must hold these games (else one WriterError naming both sizes)."""
    rows, cols = ROWS, COLS
    for g in games:
        for p in g.parts:
            try:
                geo = scan_geometry(p)
            except (TtyrecError, OSError):
                continue  # the game fails where it is converted, with its reason in the report
            rows, cols = max(rows, geo.rows), max(cols, geo.cols)
    if (out / "manifest.json").is_file():
        fields = read_json(out / "manifest.json")["fields"]
        have = next((f["shape"] for f in fields if f["name"] == "tty_chars"), None)
        if have is not None and tuple(have) != (ROWS, COLS):
            if rows > have[0] or cols > have[1]:
                raise WriterError(f"{out}: its screens are {have[1]}x{have[0]}, these games need "
                                 f"{cols}x{rows}: ingest them into a new dataset")
            return tuple(have)
    return rows, cols


def _convert(w: TrajectoryWriter, game: GameFiles, split: str, salt: str, known: frozenset[str],
             following: dict | None = None, codec: str = "blosc", steps: str = "record",
             screen: tuple[int, int] = (ROWS, COLS), threads: bool = True) -> dict[str, Any]:
    """``following``: parts of a game -> the parts of the game its worker converts next, whose
    decompression starts in a background thread while this one is converted."""
    w.set_codec(codec)  # the writer is the worker's own (parallel.run makes it)
    w.threads = threads
    nxt = following.get(tuple(game.parts)) if following else None
    if nxt:
        container.prefetch(nxt)
    try:
        return convert_game(w, game, split, salt, known, steps, screen)
    finally:
        container.forget_prefetched(game.parts)  # unused when the game was skipped or failed early


def ingest_ttyrec(sources: Iterable[str | os.PathLike], out: str | os.PathLike, workers: int = 1,
                  engine: str = "local", split: str = "train", salt: str = "ldd",
                  progress: bool = True, threads: bool = True, codec: str = "blosc",
                  follow_symlinks: bool = False, allow_empty: bool = False,
                  steps: str = "record", inputs: Inputs | None = None, screen: str = "24x80",
                  details: dict[str, Any] | None = None) -> IngestReport:
    """Ingest every game under ``sources`` into dataset ``out``; returns the report, also written to
    ``out/ingest-report.json``.
    ``codec``: of the dense arrays' chunks, "blosc" or "zstd" (smaller, slower to read).
    ``steps``: "record" (one step per terminal-output record) or "keypress" (one per logged key,
    the screen shown when it was pressed: NLE's convention); see ``convert.convert_game``.
    ``screen``: "24x80" (NLE's shape: the top-left corner of each game's terminal; the language is
    read off the whole of it) or "native" (grids as large as the largest terminal of these games,
    or of the dataset's when it has native screens already, each game's blank-padded).

    ``threads``: each worker's helper threads, for work that releases the GIL: decompressing its
    next game while it converts the current one, and compressing, counting and encoding each
    shard's files; off, all of it runs in the worker's own thread. The dataset is the same either
    way.

    Every file under ``sources`` that looks like a recording gets a report entry; what is no game
    (FIFOs, symlinks out of a directory unless ``follow_symlinks``, ...) is ``ignored`` with the
    reason. A directory with no game in it is a warning, and fails the run unless ``allow_empty``."""
    if steps not in STEPS:
        raise ValueError(f"steps {steps!r}: use one of {', '.join(STEPS)}")
    if screen not in SCREENS:
        raise ValueError(f"screen {screen!r}: use one of {', '.join(SCREENS)}")
    out = Path(out)
    t0 = time.perf_counter()
    # ``inputs``: games found elsewhere (``ingest nld`` reads them from an nle.dataset database), and
    # ``details``: what the report says of where they came from
    found = inputs if inputs is not None else find_inputs(list(sources), follow_symlinks)
    games, problems = found.games, found.problems
    out.mkdir(parents=True, exist_ok=True)
    entries: list[dict[str, Any]] = list(found.ignored)
    bar = tqdm(total=len(games), desc="ingest ttyrec", unit="game", disable=not progress)

    totals = {"frames": 0, "failed": 0}
    recovered = 0

    def make_report() -> IngestReport:
        said = {"recovered_episodes": recovered, "workers": workers, "engine": engine,
                "follow_symlinks": follow_symlinks, "followed_symlinks": found.followed, "steps": steps,
                "bad_timestamps": sum(bool(e.get("timestamps")) for e in entries), **(details or {})}
        return IngestReport({"games": len(games)}, "frames", entries, problems, time.perf_counter() - t0,
                            said, empty=found.empty, allow_empty=allow_empty)

    def take(e):
        entries.append(e)
        totals["frames"] += e["frames"]
        totals["failed"] += e["status"] == "failed"
        bar.update(1)
        bar.set_postfix(refresh=False, **totals)

    size = (ROWS, COLS) if screen == "24x80" else native_size(games, out)
    try:
        job = parallel.open_run(out, nethack_tty_fields(*size))  # holds out's writer lock until the run ends
        recovered, known = job.recovered, job.known
        _run(job, engine, games, out, workers, split, salt, known, codec, threads, problems, take, steps,
             size)
    except (OSError, parallel.ParallelError) as e:  # disk full, a worker's failure: the report says so,
        raise stopped(out, make_report(), e) from None  # nothing staged is left behind
    finally:
        bar.close()
    return make_report().write(out)


def _run(job, engine, games, out, workers, split, salt, known, codec, threads, problems, take,
         steps, size) -> None:
    sizes = [sum(p.stat().st_size for p in g.parts if p.exists()) for g in games]
    chunks = parallel.split_by_size(games, sizes, max(1, workers))
    # prefetching the next game is a local worker's (a Ray task's games are its own)
    following = ({tuple(a.parts): b.parts for c in chunks for a, b in itertools.pairwise(c)}
                 if threads and engine == "local" else None)
    convert = functools.partial(_convert, split=split, salt=salt, known=known, following=following,
                                codec=codec, steps=steps, screen=size, threads=threads)
    try:
        for e in job.run(chunks, convert, problems, engine=engine):
            take(e)
    finally:
        container.forget_prefetched()
