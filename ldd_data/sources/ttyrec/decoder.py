"""Decoding ttyrecs the way a real terminal showed them: frames of 24x80 chars, colours, cursor.

This module drives the decode (``decode``, ``decode_records``): each part's geometry is scanned
(``geometry``), its records are applied by an engine (``engines``: the ``terminal`` emulator or its
compiled twin in ``_kernel``) and frames and events are gathered into batches (``frames``).

Why our own emulator: NLE's C converter is fast but wrong in known ways (it drops the last record,
splits UTF-8 characters into one cell per byte, lets an SGR reset end DEC line drawing, ignores
scroll regions and 256-colour codes); the compiled emulators on PyPI get the text right but hand
back colours only through per-cell Python objects (slower than NLE), and pyte is ~100x slower.
Two engines implement one xterm-compatible semantics here: :class:`Terminal`, pure Python and
readable (the reference, and the fallback without Numba: a compiled regex cuts a record into
tokens, text runs are single slice writes into flat ``bytearray`` screens), and ``_kernel``, the
same machine compiled with Numba (the fast path, used when Numba is installed). Tests require
identical frames from both. ``benchmarks/ttyrec_engines.py`` measures them against NLE, pyavt
and pyte.

Conventions (what the arrays mean):

* ``tty_chars`` uint8: one byte per cell. Line-drawing glyphs (DEC special graphics, CP437
  IBMgraphics, their Unicode images) are folded to NetHack's plain ASCII symbols as NLE does
  (tables in ``charmaps``). UTF-8 recordings take one cell per character.
* ``tty_colors`` int8, NLE's encoding: foreground 0-7 for SGR 30-37, +8 when bold (SGR 1) or
  bright (SGR 90-97, 256-colour indices 8-15); a cell in the default foreground is 7, or 0 when
  it holds a blank; erased cells are 0. **Reverse video adds 16** (values 0-31), exactly as NLE
  encodes it. ``sgr="nle"`` reads colour codes as NLE's converter does instead (it ignores
  256-colour and bright codes); nle's expected colours were made that way.
* ``tty_background`` int8 (optional, ``background=True``): background 0-15, -1 for the terminal
  default. Erased cells take the current background, as xterm does.
* ``tty_cursor`` uint8 (row, col) on the 24x80 crop. A cursor outside the crop reads as row 24 /
  col 80 (NLE's "offscreen" convention); a cursor waiting to wrap after the last column reads as
  one past that column.
* ``timestamp`` float64 seconds since the epoch, of the record that produced the frame.

Frames: one per terminal-output record with a non-empty payload (v1: every record; v2/v3:
channel 0), taken after the whole record has been applied. The last record is kept. An escape
sequence or UTF-8 character cut by a record boundary takes effect in the frame of the record
that completes it.

Terminal size: v1 files do not record it, and public-server players used wide and tall terminals
(menus drawn at column 83, ``--More--`` at column 116, status lines under row 24). Each part is
scanned before it is decoded (``scan_geometry``) and emulated at the size it needs, never below
80x24; frames are the top-left 24x80 crop. A file that only addresses 24 rows scrolls at row 24,
as the real terminal did.

Keypresses (v2/v3 channel 1) belong to the frame that was on screen when the key was pressed: the
last frame before the key. ``action[t]`` is the first key pressed while frame ``t`` was the newest
(-1 if none); every key, including further keys on the same frame, is in ``FrameBatch.keys``, and
``FrameBatch.by_keypress()`` gives one row per key: exactly NLE's converter frames and
``keypresses`` for v2/v3 files (see tests). Scores (v3 channel 2): ``score[t]`` is the last score
logged while frame ``t`` was newest, carried forward (-1 before the first); each key carries the
last score logged before it (NLE's ``scores``).

Damage: :class:`TtyrecError` is raised where the file is damaged, *after* every frame decoded
before the damage has been yielded (the partial batch is flushed first), so the caller chooses
whether to keep or drop a partial game. ``err.frames`` says how many frames were yielded.
"""
from __future__ import annotations

import os
from collections.abc import Iterable, Iterator, Sequence

import numpy as np

from ..tty import COLS, ROWS
from .container import (BLOCK_RECORDS, CH_KEY, CH_OUTPUT, CH_SCORE, MAX_RECORD_BYTES, RecordBlock,
                        TtyrecError, iter_blocks)
from .engines import NumbaEngine, engine_class
from .frames import KEY_DTYPE, SCORE_DTYPE, Batch, FrameBatch
from .geometry import Geometry, scan_part

__all__ = ["DEFAULT_REPLAY_BYTES", "decode", "decode_records"]

DEFAULT_REPLAY_BYTES = 32 << 20


def decode(paths, batch_size: int = 1024, background: bool = False, version: int | None = None,
           max_record_bytes: int = MAX_RECORD_BYTES,
           geometry: Geometry | Sequence[Geometry] | None = None, sgr: str = "xterm",
           engine: str = "auto", replay_bytes: int = DEFAULT_REPLAY_BYTES,
           info_out: list | None = None, geometry_out: list | None = None,
           native: bool = False, screen: tuple[int, int] = (ROWS, COLS)) -> Iterator[FrameBatch]:
    """Decode one game (a file, or its ordered part files) into batches of at most
    ``batch_size`` frames. See the module docstring for what the arrays mean.

    Each part is read twice: a scan for its geometry, then the decode. The scan keeps the
    decompressed records for the decode when they fit in ``replay_bytes`` (32 MiB; 0 turns it
    off), so most games are decompressed once; larger parts are read again. Memory stays
    bounded: at most ``replay_bytes`` plus one batch and one 64 KiB-read block.

    ``geometry`` (one per part) skips the scan when the caller already knows it.
    ``sgr="nle"`` reproduces NLE's reading of extended colour codes (see :class:`Terminal`).
    ``engine``: "numba" (compiled, the fast path), "python" (the reference), or "auto"
    (numba when it is installed). Both give identical frames.
    ``info_out``: a list that gets each part's TtyrecInfo (compression, version) once the part
    is opened, so a caller needs no separate ``detect`` (which would decompress its start again).
    ``geometry_out``: a list that gets each part's Geometry (the terminal it was emulated at) as
    the part is opened.
    ``native``: batches of a part emulated wider or taller than 24x80 also carry the characters of
    the whole terminal (``FrameBatch.native``), what the language fields are read from; a batch
    holds frames of one terminal size (``FrameBatch.terminal``; one ends early where a part of
    another size starts), and a batch of a larger terminal holds fewer frames, so that it takes the
    memory of ``batch_size`` frames of ``screen``'s characters and colours.
    ``screen`` (rows, cols): the size of the frames handed back (default NLE's 24x80): the
    terminal's top-left corner, blank-padded (colour 0, default background) where it is smaller.
    Raises TtyrecError (after yielding every frame decoded before the damage).
    """
    if isinstance(paths, (str, bytes, os.PathLike)):
        paths = [paths]
    paths = list(paths)
    if isinstance(geometry, Geometry):
        geometry = [geometry] * len(paths)
    if geometry is not None and len(geometry) != len(paths):
        raise ValueError(f"{len(geometry)} geometries for {len(paths)} parts")
    if sgr not in ("xterm", "nle"):
        raise ValueError(f"sgr {sgr!r}: use 'xterm' or 'nle'")
    make = engine_class(engine)
    compiled = make is NumbaEngine

    def parts():
        for i, p in enumerate(paths):
            if geometry is not None:
                if geometry_out is not None:
                    geometry_out.append(geometry[i])
                yield geometry[i], iter_blocks(p, version, max_record_bytes, info_out, i)
                continue
            geo, kept, err = scan_part(p, version, max_record_bytes, None, compiled, replay_bytes, i,
                                       info_out)
            if geometry_out is not None:
                geometry_out.append(geo)
            if kept is None:
                yield geo, iter_blocks(p, version, max_record_bytes, None, i)
            else:
                yield geo, _replay(kept, err)

    return _decode_parts(parts(), batch_size, background, sgr, make, native, tuple(screen))


def _replay(blocks: list, err):
    yield from blocks
    if err is not None:
        raise err


def decode_records(parts: Iterable[tuple[Geometry, Iterable[tuple]]], batch_size: int = 1024,
                   background: bool = False, sgr: str = "xterm",
                   engine: str = "auto", native: bool = False) -> Iterator[FrameBatch]:
    """Decode record streams that did not come from files: ``parts`` yields
    ``(Geometry, iterable of (sec, usec, channel, data))``, one per part (``native``: as in
    ``decode``)."""
    if sgr not in ("xterm", "nle"):
        raise ValueError(f"sgr {sgr!r}: use 'xterm' or 'nle'")

    def blocks(records, part):
        rows: list = []
        for r in records:
            rows.append(r)
            if len(rows) == BLOCK_RECORDS:
                yield _block_of(rows, part)
                rows = []
        if rows:
            yield _block_of(rows, part)

    gen = ((geo, blocks(recs, i)) for i, (geo, recs) in enumerate(parts))
    return _decode_parts(gen, batch_size, background, sgr, engine_class(engine), native)


def _block_of(rows: list, part: int) -> RecordBlock:
    lens = np.array([len(r[3]) for r in rows], np.int64)
    end = np.cumsum(lens)
    return RecordBlock(np.array([r[0] for r in rows], np.int64), np.array([r[1] for r in rows], np.int64),
                       np.array([r[2] for r in rows], np.uint8), end - lens, end,
                       b"".join(r[3] for r in rows), 0, 0, part)


def _decode_parts(parts, batch_size: int, background: bool, sgr: str, make,
                  native: bool = False, screen: tuple[int, int] = (ROWS, COLS)) -> Iterator[FrameBatch]:
    if batch_size < 1:
        raise ValueError("batch_size must be >= 1")
    B = int(batch_size)

    def frames_for(term) -> int:
        # a batch that also keeps the whole terminal (Batch.native: larger than the screen either
        # way) holds fewer frames, so that it takes the memory of B frames of chars and colours
        if not native or term is None or (term[0] <= screen[0] and term[1] <= screen[1]):
            return B
        grids = 2 * screen[0] * screen[1]
        return max(1, B * grids // (grids + term[0] * term[1]))

    bt = Batch(0, B, background, None, native, screen)
    eng = None
    frames = 0          # frames decoded so far (global index of the next one)
    last_score = -1
    try:
        for geo, blocks in parts:
            if eng is None:
                eng = make(geo, sgr)
            else:
                eng.resize(geo)
            term = tuple(eng.shape)
            if term != bt.terminal:  # one terminal size per batch
                if bt.n:
                    yield bt.result()
                    bt = Batch(frames, frames_for(term), background, term, native, screen)
                else:  # nothing in it yet but events before the first frame: they move over
                    nxt = Batch(frames, frames_for(term), background, term, native, screen)
                    nxt.keys, nxt.scores = bt.keys, bt.scores
                    bt = nxt
            for blk in blocks:
                n = len(blk)
                ch = blk.channel
                is_frame = (ch == CH_OUTPUT) & (blk.end > blk.start)
                recs = np.flatnonzero(is_frame)
                nf = len(recs)
                # global index of the newest frame at each record (the frame a key follows)
                newest = np.cumsum(is_frame) + (frames - 1)
                ts = blk.sec + blk.usec * 1e-6
                prev_score = last_score
                # scores: value in effect after each record (carried forward)
                sidx = np.flatnonzero(ch == CH_SCORE)
                eff = None
                if len(sidx):
                    buf = np.frombuffer(blk.buf, np.uint8)
                    sb = buf[blk.start[sidx][:, None] + np.arange(4)].copy()
                    svals = sb.view("<i4").reshape(-1)
                    at = np.full(n, -1, np.int64)
                    at[sidx] = np.arange(len(sidx))
                    at = np.maximum.accumulate(at)
                    eff = np.where(at >= 0, svals[np.maximum(at, 0)], last_score)
                    # the frame before this block (still in this batch) takes scores logged
                    # before the block's first frame
                    upto = recs[0] - 1 if nf else n - 1
                    if frames > 0 and upto >= 0 and (at[upto] >= 0) and bt.n > 0:
                        bt.score[bt.n - 1] = eff[upto]
                    frame_scores = eff[np.append(recs[1:] - 1, n - 1)] if nf else None
                    last_score = int(eff[-1])
                    sev = np.empty(len(sidx), SCORE_DTYPE)
                    sev["frame"], sev["score"], sev["timestamp"] = newest[sidx], svals, ts[sidx]
                else:
                    frame_scores = None
                    sev = None
                kidx = np.flatnonzero(ch == CH_KEY)
                if len(kidx):
                    buf = np.frombuffer(blk.buf, np.uint8)
                    kev = np.empty(len(kidx), KEY_DTYPE)
                    kev["frame"], kev["key"], kev["timestamp"] = (newest[kidx],
                                                                  buf[blk.start[kidx]], ts[kidx])
                    kev["score"] = eff[kidx] if eff is not None else prev_score
                else:
                    kev = None
                pos = 0
                while True:
                    take = min(bt.B - bt.n, nf - pos)
                    if take > 0:
                        sel = recs[pos:pos + take]
                        i0 = bt.n
                        eng.run(blk.buf, blk.start[sel], blk.end[sel], bt.chars, bt.colors, bt.bg,
                                bt.cursor, i0, bt.native)
                        bt.ts[i0:i0 + take] = ts[sel]
                        bt.part[i0:i0 + take] = blk.part
                        if frame_scores is not None:
                            bt.score[i0:i0 + take] = frame_scores[pos:pos + take]
                        else:
                            bt.score[i0:i0 + take] = last_score
                        bt.n += take
                        pos += take
                        frames += take
                    lo, hi = bt.start, bt.start + bt.n  # frames of this batch
                    if kev is not None:
                        f = kev["frame"]
                        m = ((f >= lo) & (f < hi)) | ((f < 0) & (lo == 0))
                        if m.any():
                            sub = kev[m]
                            bt.keys.append(sub)
                            inb = sub[sub["frame"] >= 0]
                            uf, first = np.unique(inb["frame"], return_index=True)
                            slot = uf - lo
                            free = bt.action[slot] < 0
                            bt.action[slot[free]] = inb["key"][first[free]]
                    if sev is not None:
                        f = sev["frame"]
                        m = ((f >= lo) & (f < hi)) | ((f < 0) & (lo == 0))
                        if m.any():
                            bt.scores.append(sev[m])
                    if pos < nf:  # more frames in this block: the batch is full
                        yield bt.result()
                        bt = Batch(frames, bt.B, background, bt.terminal, native, screen)
                        continue
                    break
    except TtyrecError as e:
        e.frames = frames
        if bt.n or bt.events():
            yield bt.result()
        raise
    if bt.n or bt.events():
        yield bt.result()
