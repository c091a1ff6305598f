"""The terminal size and text encoding a ttyrec part needs, found by one streaming scan.

v1 files do not record the terminal size, and public-server players used wide and tall terminals
(menus drawn at column 83, ``--More--`` at column 116, status lines under row 24). Each part is
scanned before it is decoded and emulated at the size it needs, never below 80x24 (``decoder``
hands back the top-left 24x80 crop). Two scanners with one answer: a regex reference and a
compiled twin (``_scan_kernel``), used when Numba is installed.
"""
from __future__ import annotations

import codecs
import re
from dataclasses import dataclass

import numpy as np

from ...jit import HAVE_NUMBA
from ..tty import COLS, ROWS
from .container import CH_OUTPUT, MAX_RECORD_BYTES, RecordBlock, TtyrecError, iter_blocks

__all__ = ["MAX_COLS", "MAX_ROWS", "Geometry", "scan_geometry", "scan_part"]

MAX_COLS, MAX_ROWS = 1024, 512  # a file addressing further than this is emulated at this size

# Geometry scan: sequences that address a row or column; after an absolute column (a cursor
# move or a carriage return), the plain text that follows, with the colour / erase / cursor-forward
# sequences it may contain, whose end is a column the player's screen had.
_ADDR = re.compile(rb"(?:\x1b\[(\d*)(?:;(\d*))?([Hfdr`G])|(\r\n?))((?:[\x20-\x7e]|\x1b\[[0-9;]*[mKC])*)")
_RUN_ESC = re.compile(rb"\x1b\[([0-9;]*)([mKC])")


def _run_width(run: bytes) -> int:
    """Columns a scanned run advances: printable bytes plus cursor-forward counts."""
    if b"\x1b" not in run:
        return len(run)
    width = len(_RUN_ESC.sub(b"", run))
    for arg, f in _RUN_ESC.findall(run):
        if f == b"C":
            width += int(arg.split(b";")[0] or 1)
    return width



@dataclass(frozen=True)
class Geometry:
    """What a part file needs its terminal to be: the size it addresses and its text encoding."""

    cols: int
    rows: int
    encoding: str  # "utf-8" or "cp437"
    addressed_cols: int = 0
    addressed_rows: int = 0



def _geometry(max_r: int, max_c: int, utf8: bool) -> Geometry:
    rows = min(max(ROWS, max_r), MAX_ROWS)
    cols = min(max(COLS, max_c), MAX_COLS)
    return Geometry(cols, rows, "utf-8" if utf8 else "cp437", max_c, max_r)


class _Scanner:
    """Streaming geometry scan over blocks (compiled, or the regex reference)."""

    def __init__(self, extent: bool, compiled: bool):
        self.extent, self.compiled = extent, compiled
        if compiled:
            from . import _scan_kernel as k  # needs Numba: imported only when compiled
            self.k, self.sc = k, k.new_scan(extent)
        else:
            self.max_r = self.max_c = 0
            self.dec = codecs.getincrementaldecoder("utf-8")()
            self.utf8 = True
            self.tail = b""
            self.pending: list[bytes] = []
            self.size = 0

    def add(self, blk: RecordBlock) -> None:
        sel = (blk.channel == CH_OUTPUT) & (blk.end > blk.start)
        if self.compiled:
            self.k.scan_records(np.frombuffer(blk.buf, np.uint8), blk.start[sel], blk.end[sel],
                                self.sc)
            return
        buf = blk.buf
        for a, b in zip(blk.start[sel].tolist(), blk.end[sel].tolist()):
            self.pending.append(buf[a:b])
            self.size += b - a
        if self.size > (1 << 20):
            self._scan_pending()

    def _scan_pending(self) -> None:
        blob = b"".join(self.pending)
        self.pending, self.size = [], 0
        if self.utf8:
            try:
                self.dec.decode(blob)
            except UnicodeDecodeError:
                self.utf8 = False
        # A token cut where two blobs meet is found again in tail + blob (a maximum does not
        # mind being counted twice).
        for a, b, f, cr, run in _ADDR.findall(self.tail + blob):
            if cr:
                col = 1
            elif f == b"H" or f == b"f":
                self.max_r = max(self.max_r, int(a or 1))
                col = int(b or 1)
            elif f == b"d":
                self.max_r = max(self.max_r, int(a or 1))
                continue
            elif f == b"r":
                if b:
                    self.max_r = max(self.max_r, int(b))
                continue
            else:  # G `
                col = int(a or 1)
            if self.extent and run and col + len(run) - 1 > self.max_c:
                col += _run_width(run) - 1
            self.max_c = max(self.max_c, col)
        self.tail = blob[-256:]

    def result(self) -> Geometry:
        if self.compiled:
            k, sc = self.k, self.sc
            k.scan_finish(sc)
            return _geometry(int(sc[k.SC_MAXR]), int(sc[k.SC_MAXC]), not sc[k.SC_UBAD])
        if self.pending:
            self._scan_pending()
        return _geometry(self.max_r, self.max_c, self.utf8)


def scan_geometry(path, version: int | None = None, max_record_bytes: int = MAX_RECORD_BYTES,
                  text_extent: bool | None = None, compiled: bool | None = None) -> Geometry:
    """One streaming pass over a file: the terminal size it needs and whether its output is UTF-8.

    Size: the largest row and column that cursor positioning and scroll regions address, and with
    ``text_extent`` (default: for v1 files) the column where text written from a known column
    (after a cursor move or a carriage return; colour, erase and cursor-forward sequences may be
    inside it) ends; never below 80x24, at most MAX_COLS x MAX_ROWS. Public-server players had
    wide terminals and NetHack fits its text to the real width, so where its text ends is evidence
    of that width; NLE's recorder (v2/v3) writes to a fixed 80x24 terminal that wraps long lines,
    so only addressing counts there.

    Encoding: output that is not valid UTF-8 is CP437 (IBMgraphics).
    Raises TtyrecError like the decoder does.
    """
    geo, _, err = scan_part(path, version, max_record_bytes, text_extent, compiled, 0, 0)
    if err is not None:
        raise err
    return geo


def scan_part(path, version, max_record_bytes, text_extent, compiled, keep_bytes, part, info_out=None):
    """(Geometry, the blocks when they fit in keep_bytes else None, TtyrecError or None).

    On damage the geometry is that of the records before it, so they can still be decoded.
    The file's TtyrecInfo is appended to ``info_out`` when given."""
    if compiled is None:
        compiled = HAVE_NUMBA
    info: list = [] if info_out is None else info_out
    n_info = len(info)
    scanner = None
    kept: list | None = [] if keep_bytes > 0 else None
    kept_bytes, last_buf = 0, None
    err = None
    try:
        for blk in iter_blocks(path, version, max_record_bytes, info, part):
            if scanner is None:
                extent = info[n_info].version == 1 if text_extent is None else text_extent
                scanner = _Scanner(extent, compiled)
            scanner.add(blk)
            if kept is not None:
                kept_bytes += 33 * len(blk)  # the record arrays
                if blk.buf is not last_buf:
                    kept_bytes += len(blk.buf)
                    last_buf = blk.buf
                if kept_bytes > keep_bytes:
                    kept = None
                else:
                    kept.append(blk)
    except TtyrecError as e:
        err = e
        if scanner is None:  # nothing readable at all
            raise
    return scanner.result(), kept, err
