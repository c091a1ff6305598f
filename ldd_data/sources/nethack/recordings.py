"""Ingest NetHack screen recordings (ttyrec) into a dataset: discovery, decoding, language, writing.

One game (its ordered part files) is one source and one episode. Its source key is the sha256 of
its files' sha256s, so a rerun skips games already in, and a game whose file changed is new.
A game that fails to decode leaves nothing behind and is reported; the others go on.

Parallel runs (``workers > 1`` or the Ray engine) give each worker its own dataset directory under
``<out>/_workers/`` and absorb them all into ``out`` at the end (one manifest merge); an
interrupted run's worker directories are absorbed first when the command is run again.
"""
from __future__ import annotations

import functools
import hashlib
import itertools
import os
import time
import traceback
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import pyarrow as pa

from ... import parallel
from ...format.files import atomic_write_json, sha256_file
from ...format.schema import Provenance
from ...format.writer import TrajectoryWriter
from .layout import GameFiles, discover
from .screen import NETHACK_TTY_FIELDS, language_fields
from .xlogfile import episode_metadata

CONVERTER = "ldd.ttyrec"
CONVERTER_VERSION = "1"
LICENCE = "NetHack General Public License"
REPORT = "ingest-report.json"
WORKERS_DIR = parallel.WORKERS_DIR
BATCH = 1024


def game_key(game: GameFiles) -> tuple[str, list[str]]:
    """(source key, sha256 of each part)."""
    shas = [sha256_file(p) for p in game.parts]
    key = shas[0] if len(shas) == 1 else hashlib.sha256("\n".join(shas).encode()).hexdigest()
    return key, shas


def _episode_header(game: GameFiles, key: str, shas: list[str], salt: str, info=None) -> dict[str, Any]:
    """``info``: the first part's TtyrecInfo when the decoder already read it."""
    if info is None:
        from ..ttyrec import detect
        info = detect(game.parts[0])
    meta: dict[str, Any] = {"layout": game.layout, "parts": game.rel, "part_sha256": shas,
                            "ttyrec_version": info.version, "compression": info.compression,
                            "decoder": f"{CONVERTER} {CONVERTER_VERSION}"}
    won = score = death = None
    if game.game is not None:
        meta["xlogfile"] = episode_metadata(game.game, salt)
        won, score, death = game.game.won, game.game.fields.get("points"), game.game.death
    else:
        meta["xlogfile"] = None
    return {"meta": meta, "won": won, "score": None if score is None else float(score), "death": death,
            "version": info.version}


def convert_game(w: TrajectoryWriter, game: GameFiles, split: str = "train", salt: str = "ldd",
                 known: frozenset[str] = frozenset()) -> dict[str, Any]:
    """Decode one game into the writer; returns its report entry (never raises for bad input).
    ``known``: source keys already in the target dataset (a worker's writer cannot see them)."""
    from ..ttyrec import decode
    rel = game.rel
    entry: dict[str, Any] = {"source": rel[0] if len(rel) == 1 else rel, "layout": game.layout}
    t0 = time.perf_counter()
    try:
        key, shas = game_key(game)
    except OSError as e:
        return {**entry, "status": "failed", "error": f"{game.parts[0]}: unreadable ({e.strerror or e})", "frames": 0}
    entry["sha256"] = key
    if key in known or w.has_source(key):
        return {**entry, "status": "skipped", "frames": 0}
    frames = 0
    try:
        infos: list = []
        batches = decode(game.parts, batch_size=BATCH, info_out=infos)
        first = next(batches, None)  # opens the first part: its format is known from here on
        head = _episode_header(game, key, shas, salt, infos[0] if infos else None)
        with w.source(key, path=rel[0], converter=CONVERTER, converter_version=CONVERTER_VERSION,
                      licence=LICENCE, parts=rel):
            h = w.begin_episode("ttyrec", split, task="play NetHack",
                                provenance=Provenance(rel[0], key, CONVERTER, CONVERTER_VERSION, LICENCE),
                                metadata=head["meta"])
            last_score = None
            for batch in itertools.chain([first] if first is not None else [], batches):
                steps = _steps(batch, head["version"], last_score)
                if len(batch.score):
                    known = batch.score[batch.score >= 0]
                    last_score = int(known[-1]) if len(known) else last_score
                h.append(steps)
                frames += len(batch)
            if frames == 0:
                raise ValueError("no terminal output in the recording")
            h.finish(won=head["won"], score=head["score"], death=head["death"])
    except Exception as e:  # any failure of one game is reported, and the next game goes on
        from ..ttyrec import TtyrecError
        msg = str(e) if isinstance(e, (TtyrecError, ValueError, OSError)) else (
            f"{type(e).__name__}: {e} ({traceback.format_exc(limit=3).splitlines()[-3].strip()})")
        if not any(str(p) in msg for p in game.parts):
            msg = f"{game.parts[0]}: {msg}"
        return {**entry, "status": "failed", "error": msg, "frames": 0}
    return {**entry, "status": "ok", "frames": frames, "xlogfile": game.game is not None,
            "seconds": round(time.perf_counter() - t0, 3)}


_SOURCES = pa.array(["none", "logged"], pa.string())


def _steps(batch, version: int, last_score: int | None) -> dict[str, Any]:
    chars = batch.tty_chars
    steps: dict[str, Any] = {"tty_chars": chars, "tty_colors": batch.tty_colors, "tty_cursor": batch.tty_cursor,
                             "timestamp": batch.timestamp, **language_fields(chars, arrays=True)}
    if version >= 2:  # keypresses are logged: the key pressed after each frame
        act = batch.action.astype(np.int64)
        steps["action"] = pa.array(act, pa.int64(), mask=act < 0)
        steps["action_source"] = _SOURCES.take(pa.array((act >= 0).view(np.int8)))
    if version >= 3:  # in-game score: its change is the reward, as in NLE's score task
        score = batch.score.astype(np.float64)
        prev = np.concatenate([[np.nan if last_score is None else last_score], score[:-1]])
        scored = (score >= 0) & (prev >= 0)
        steps["reward"] = pa.array(np.where(scored, score - prev, np.nan), pa.float64(), mask=~scored)
    return steps


def _convert(w: TrajectoryWriter, game: GameFiles, split: str, salt: str, known: frozenset[str],
             following: dict | None = None, codec: str = "lz4") -> dict[str, Any]:
    """``following``: parts of a game -> the parts of the game its worker converts next, whose
    decompression starts in a background thread while this one is converted."""
    from ..ttyrec.container import forget_prefetched, prefetch
    w.set_codec(codec)  # the writer is the worker's own (parallel.run makes it)
    nxt = following.get(tuple(game.parts)) if following else None
    if nxt:
        prefetch(nxt)
    try:
        return convert_game(w, game, split, salt, known)
    finally:
        forget_prefetched(game.parts)  # unused when the game was skipped or failed early


def ingest_ttyrec(sources: Iterable[str | os.PathLike], out: str | os.PathLike, workers: int = 1,
                  engine: str = "local", split: str = "train", salt: str = "ldd",
                  progress: bool = True, prefetch: bool = True, codec: str = "lz4") -> dict[str, Any]:
    """Ingest every game under ``sources`` into dataset ``out``; writes ``out/ingest-report.json``.
    ``codec``: of the dense arrays' chunks, "lz4" or "zstd" (smaller, slower to read).

    ``prefetch``: each worker decompresses its next game in a second thread while it converts the
    current one (bz2 releases the GIL); the dataset is the same either way."""
    from tqdm import tqdm

    out = Path(out)
    t0 = time.perf_counter()
    games, problems = discover(list(sources))
    out.mkdir(parents=True, exist_ok=True)
    recovered = parallel.recover(out, NETHACK_TTY_FIELDS)
    known = parallel.known_sources(out)
    entries: list[dict[str, Any]] = []
    bar = tqdm(total=len(games), desc="ingest ttyrec", unit="game", disable=not progress)

    totals = {"frames": 0, "failed": 0}

    def take(e):
        entries.append(e)
        totals["frames"] += e["frames"]
        totals["failed"] += e["status"] == "failed"
        bar.update(1)
        bar.set_postfix(refresh=False, **totals)

    if engine == "ray":
        from .ray_engine import run_ray
        for e in run_ray(games, out, max(1, workers), split, salt, known, codec=codec):
            take(e)
    else:
        sizes = [sum(p.stat().st_size for p in g.parts if p.exists()) for g in games]
        chunks = parallel.split_by_size(games, sizes, max(1, workers))
        following = {tuple(a.parts): b.parts for c in chunks for a, b in zip(c, c[1:])} if prefetch else None
        convert = functools.partial(_convert, split=split, salt=salt, known=known, following=following,
                                    codec=codec)
        try:
            for e in parallel.run(chunks, out, NETHACK_TTY_FIELDS, convert, problems):
                take(e)
        finally:
            from ..ttyrec.container import forget_prefetched
            forget_prefetched()
    bar.close()
    seconds = time.perf_counter() - t0
    report = {"sources": entries, "problems": problems,
              "summary": {"games": len(games), "ok": sum(e["status"] == "ok" for e in entries),
                          "skipped": sum(e["status"] == "skipped" for e in entries),
                          "failed": sum(e["status"] == "failed" for e in entries),
                          "frames": sum(e["frames"] for e in entries), "seconds": round(seconds, 3),
                          "recovered_episodes": recovered, "workers": workers, "engine": engine}}
    atomic_write_json(out / REPORT, report)
    return report
