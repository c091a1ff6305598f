"""One NetHack game (its ordered ttyrec parts) into a writer: decode, read the language, write.

Every ingest calls :func:`convert_game` (``recordings``, ``nld``), in this process, forked workers or
Ray tasks (``ldd_data.parallel``). A game is one source and one episode; its source
key is the sha256 of its files' sha256s, so a rerun skips games already in and a game whose file
changed is new. A game that fails to decode leaves nothing behind and comes back as a failed entry.
"""
from __future__ import annotations

import hashlib
import itertools
import logging
import time
import traceback
from collections.abc import Iterator
from typing import Any

import numpy as np
import pyarrow as pa

from ...format.files import sha256_file
from ...format.schema import Provenance
from ...format.writer import TrajectoryWriter
from ..report import is_write_error
from ..tty import COLS, ROWS
from ..ttyrec import TtyrecError, decode, detect
from .layout import GameFiles
from .screen import language_fields
from .xlogfile import episode_metadata

CONVERTER = "ldd.ttyrec"
CONVERTER_VERSION = "1"
LICENCE = "NetHack General Public License"
# Frames decoded, parsed and appended at a time (8192 frames of 24x80 characters and colours are
# ~31 MiB; a batch that also keeps a wider terminal holds fewer, ``decode``). Each batch costs a few
# ms of Python besides its frames: 8192 ingests ~1.2x as fast as 1024.
BATCH = 8192
STEPS = ("record", "keypress")
log = logging.getLogger(__name__)


def terminal(geometries: list) -> dict[str, Any]:
    """The terminal a game was played in, as inferred from its parts (``Geometry`` each): the
    largest size any part needed (never below 80x24), and each part's size and text encoding."""
    parts = [{"cols": g.cols, "rows": g.rows, "encoding": g.encoding} for g in geometries]
    return {"cols": max(p["cols"] for p in parts), "rows": max(p["rows"] for p in parts), "parts": parts}


def game_key(game: GameFiles) -> tuple[str, list[str]]:
    """(source key, sha256 of each part)."""
    shas = [sha256_file(p) for p in game.parts]
    key = shas[0] if len(shas) == 1 else hashlib.sha256("\n".join(shas).encode()).hexdigest()
    return key, shas


def _episode_header(game: GameFiles, key: str, shas: list[str], salt: str, info=None) -> dict[str, Any]:
    """``info``: the first part's TtyrecInfo when the decoder already read it."""
    if info is None:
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
    return {"meta": meta, "won": won, "score": None if score is None else float(score), "death": death}


def convert_game(w: TrajectoryWriter, game: GameFiles, split: str = "train", salt: str = "ldd",
                 known: frozenset[str] = frozenset(), steps: str = "record",
                 screen: tuple[int, int] = (ROWS, COLS)) -> dict[str, Any]:
    """Decode one game into the writer; returns its report entry (never raises for bad input).
    ``known``: source keys already in the target dataset (a worker's writer cannot see them).
    ``steps``: "record", one step per terminal-output record (every screen the player saw), or
    "keypress", one step per logged key with the screen shown when it was pressed (NLE's and
    NLD's convention; v2/v3 files only). ``screen`` (rows, cols): the size of the stored grids, the
    terminal's top-left corner (NLE's 24x80) or, as large as every game's terminal, the whole of it
    blank-padded."""
    if steps not in STEPS:
        raise ValueError(f"steps {steps!r}: use one of {', '.join(STEPS)}")
    rel = game.rel
    entry: dict[str, Any] = {"source": rel[0] if len(rel) == 1 else rel, "layout": game.layout}
    t0 = time.perf_counter()
    try:
        key, shas = game_key(game)
    except OSError as e:
        return {**entry, "status": "failed", "error": f"{game.parts[0]}: unreadable ({e.strerror or e})",
                "frames": 0}
    entry["sha256"] = key
    if key in known or w.has_source(key):
        return {**entry, "status": "skipped", "frames": 0}
    frames = 0
    try:
        infos: list = []
        geometries: list = []
        # native: the language is read off the whole terminal of a wide game, the grids cropped
        batches = decode(game.parts, batch_size=BATCH, info_out=infos, geometry_out=geometries, native=True,
                         screen=screen)
        batches = _with_steps(batches, infos, game.parts[0], steps)
        first = next(batches, None)  # opens the first part: its format is known from here on
        head = _episode_header(game, key, shas, salt, infos[0] if infos else None)
        head["meta"]["steps"] = steps
        with w.source(key, path=rel[0], converter=CONVERTER, converter_version=CONVERTER_VERSION,
                      licence=LICENCE, parts=rel):
            h = w.begin_episode("ttyrec", split, task="play NetHack",
                                provenance=Provenance(rel[0], key, CONVERTER, CONVERTER_VERSION, LICENCE),
                                metadata=head["meta"])
            clock = _Clock()
            for batch, rows in itertools.chain([first] if first is not None else [], batches):
                clock.check(batch.timestamp)
                if len(rows["timestamp"]):
                    h.append(rows)
                frames += len(rows["timestamp"])
            if frames == 0:
                raise ValueError("no terminal output in the recording" if steps == "record" else
                                 "no keypress logged while a frame was on screen")
            h.finish(won=head["won"], score=head["score"], death=head["death"],
                     metadata={"terminal": terminal(geometries)})
    except Exception as e:  # noqa: BLE001 - any failure of one game is reported, the next goes on
        if is_write_error(e):
            raise  # the disk is full (or read-only): no later game would fare better
        msg = str(e) if isinstance(e, (TtyrecError, ValueError, OSError)) else (
            f"{type(e).__name__}: {e} ({traceback.format_exc(limit=3).splitlines()[-3].strip()})")
        if not any(str(p) in msg for p in game.parts):
            msg = f"{game.parts[0]}: {msg}"
        return {**entry, "status": "failed", "error": msg, "frames": 0}
    done = {**entry, "status": "ok", "frames": frames, "xlogfile": game.game is not None,
            "seconds": round(time.perf_counter() - t0, 3)}
    if clock.negative or clock.backwards:
        done["timestamps"] = {"negative": clock.negative, "backwards": clock.backwards}
        done["warnings"] = [(f"{game.parts[0]}: {clock.negative} negative and {clock.backwards} backwards "
                             "frame timestamps (stored as recorded)")]
        log.warning("%s", done["warnings"][0])
    return done


def _with_steps(batches: Iterator, infos: list, first_part, steps: str) -> Iterator[tuple]:
    """(batch, its steps for the writer) for each decoded batch. Keypress steps of a v1 file (it logs
    no keys) are refused at its first batch, before anything is written."""
    version = last_score = None
    for batch in batches:
        if version is None:  # the decoder has opened the first part: its TtyrecInfo is in infos
            version = (infos[0] if infos else detect(first_part)).version
            if steps == "keypress" and version < 2:
                raise ValueError(f"{first_part}: ttyrec v{version} logs no keypresses, so it has no "
                                 "keypress steps (ingest it with --steps record)")
        if steps == "keypress":
            rows, last_score = _keypress_steps(batch, last_score)
        else:
            rows = _steps(batch, version, last_score)
            if len(batch.score):
                logged = batch.score[batch.score >= 0]
                last_score = int(logged[-1]) if len(logged) else last_score
        yield batch, rows


class _Clock:
    """Counts frame timestamps that are negative or earlier than the one before (a recording's clock
    is wall time: such frames come from a damaged or edited file, and are stored as they are)."""

    def __init__(self):
        self.last, self.negative, self.backwards = None, 0, 0

    def check(self, ts: np.ndarray) -> None:
        if not len(ts):
            return
        ts = np.asarray(ts, dtype=np.float64)
        self.negative += int((ts < 0).sum())
        prev = np.concatenate([[ts[0] if self.last is None else self.last], ts[:-1]])
        self.backwards += int((ts < prev).sum())
        self.last = float(ts[-1])


_SOURCES = pa.array(["none", "logged"], pa.string())


def _screens(batch, chars: np.ndarray, native: np.ndarray | None = None) -> np.ndarray:
    """What the language is read off: the whole terminal of each frame (``chars`` are the frames,
    ``native`` the whole terminal where it is larger; a frame larger than the terminal is cut to
    it, so padding never moves the status lines)."""
    if native is None:
        native = batch.native
    if native is not None:
        return native
    rows, cols = batch.terminal or chars.shape[1:]
    return chars if (rows, cols) == chars.shape[1:] else chars[:, :rows, :cols]


def _key_lists(frame_of: np.ndarray, n: int, keys: np.ndarray, times: np.ndarray) -> tuple:
    """``keys`` and ``key_times`` list columns of n steps: event i (key, time) belongs to step
    frame_of[i] (ascending, 0 <= frame_of < n); a step without one gets an empty list."""
    off = np.zeros(n + 1, np.int32)
    np.cumsum(np.bincount(frame_of, minlength=n), out=off[1:])
    offsets = pa.array(off)
    return (pa.ListArray.from_arrays(offsets, pa.array(keys.astype(np.uint8))),
            pa.ListArray.from_arrays(offsets, pa.array(times.astype(np.float64))))


def _steps(batch, version: int, last_score: int | None) -> dict[str, Any]:
    chars = batch.tty_chars
    screens = _screens(batch, chars)
    steps: dict[str, Any] = {"tty_chars": chars, "tty_colors": batch.tty_colors,
                             "tty_cursor": batch.tty_cursor, "timestamp": batch.timestamp,
                             **language_fields(screens, arrays=True)}
    if version >= 2:  # keypresses are logged: the key pressed after each frame
        act = batch.action.astype(np.int64)
        steps["action"] = pa.array(act, pa.int64(), mask=act < 0)
        steps["action_source"] = _SOURCES.take(pa.array((act >= 0).view(np.int8)))
        # every key pressed while the frame was newest, in order (keys before the first frame
        # of the game belong to no frame: left out, as NLE does)
        k = batch.keys[batch.keys["frame"] >= 0]
        steps["keys"], steps["key_times"] = _key_lists(k["frame"] - batch.start, len(batch), k["key"],
                                                       k["timestamp"])
    if version >= 3:  # in-game score: its change is the reward, as in NLE's score task
        score = batch.score.astype(np.float64)
        prev = np.concatenate([[np.nan if last_score is None else last_score], score[:-1]])
        scored = (score >= 0) & (prev >= 0)
        steps["reward"] = pa.array(np.where(scored, score - prev, np.nan), pa.float64(), mask=~scored)
    return steps


def _keypress_steps(batch, last_score: int | None) -> tuple[dict[str, Any], int | None]:
    """One step per key of the batch (``FrameBatch.by_keypress``): the screen when it was pressed,
    the key as ``action``, the key's time; the reward is the change of the score logged before each
    key since the key before (v3, as in record steps). Returns the steps and the last such score."""
    k = batch.by_keypress()
    n = len(k["action"])
    act = k["action"].astype(np.int64)
    steps: dict[str, Any] = {"tty_chars": k["tty_chars"], "tty_colors": k["tty_colors"],
                             "tty_cursor": k["tty_cursor"], "timestamp": k["timestamp"],
                             **language_fields(_screens(batch, k["tty_chars"], k.get("native")), arrays=True),
                             "action": pa.array(act, pa.int64()), "action_source": "logged"}
    steps["keys"], steps["key_times"] = _key_lists(np.arange(n), n, k["action"], k["timestamp"])
    score = k["score"].astype(np.float64)
    prev = np.concatenate([[-1.0 if last_score is None else last_score], score[:-1]])
    scored = (score >= 0) & (prev >= 0)
    steps["reward"] = pa.array(np.where(scored, score - prev, np.nan), pa.float64(), mask=~scored)
    logged = score[score >= 0]
    return steps, (int(logged[-1]) if len(logged) else last_score)
