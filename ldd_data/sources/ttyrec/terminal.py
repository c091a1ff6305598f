"""Decoding ttyrecs the way a real terminal showed them: frames of 24x80 chars, colours, cursor.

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

import codecs
import importlib.util
import os
import re
from dataclasses import dataclass
from typing import Iterable, Iterator, Sequence

import numpy as np

from . import charmaps
from .container import (BLOCK_RECORDS, CH_KEY, CH_OUTPUT, CH_SCORE, MAX_RECORD_BYTES,
                        RecordBlock, TtyrecError, iter_blocks)

__all__ = ["Terminal", "Geometry", "FrameBatch", "scan_geometry", "decode", "decode_records",
           "ROWS", "COLS", "MAX_COLS", "MAX_ROWS"]

ROWS, COLS = 24, 80
MAX_COLS, MAX_ROWS = 1024, 512  # a file addressing further than this is emulated at this size
_CARRY_LIMIT = 4096  # a pending CSI longer than this (absurd parameters) is cut

# Tokens of terminal output. findall() hands back one tuple per token:
#  1 text run | 2,3,4 CSI params, intermediates, final | 5,6 ESC intermediates, final |
#  7 string sequence (OSC/DCS/APC/PM/SOS), ended by BEL, ST or the next ESC |
#  8 incomplete sequence at the end of the chunk (carried to the next) |
#  9 abandoned sequence (interrupted by a byte that cannot continue it) | 10 one control byte.
# An interrupting byte is then read on its own, as a real terminal's parser does.
_TOKEN = re.compile(
    rb"([^\x00-\x1f\x7f]+)"
    rb"|\x1b\[([0-?]*)([ -/]*)([@-~])"
    rb"|\x1b([ -/]*)([0-OQ-WYZ\\`-~])"
    rb"|(\x1b[\]P_^X][^\x07\x1b]*(?:\x07|\x1b\\|(?=\x1b[^\\])))"
    rb"|(\x1b(?:\[[0-?]*[ -/]*|[\]P_^X][^\x07\x1b]*\x1b?|[ -/]*))\Z"
    rb"|(\x1b\[[0-?]*[ -/]*|\x1b[ -/]+)"
    rb"|([\x00-\x1f\x7f])",
    re.S,
)
_STRING_BODY = re.compile(rb"(\x1b[\]P_^X])[^\x07\x1b]*(\x1b?)\Z", re.S)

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


_BLANK = 0x20
# Colour bytes for a run in the default foreground: blank -> 0, anything else -> 7 (+16 reverse).
_DEFAULT_FG = bytes([0 if b == _BLANK else 7 for b in range(256)])
_DEFAULT_FG_REV = bytes([16 if b == _BLANK else 23 for b in range(256)])


def _utf8_incomplete_tail(b: bytes) -> int:
    """How many bytes at the end of ``b`` start a UTF-8 character that is not complete yet."""
    n = len(b)
    for k in range(1, min(4, n) + 1):
        c = b[n - k]
        if c < 0x80:
            return 0
        if c >= 0xC0:
            need = 2 if c < 0xE0 else 3 if c < 0xF0 else 4
            return k if k < need else 0
    return 0


def _xterm256_to_16(n: int) -> int:
    if n < 16:
        return n
    if n >= 232:  # grey ramp
        g = (n - 232) * 10 + 8
        return 0 if g < 48 else 8 if g < 128 else 7 if g < 200 else 15
    n -= 16
    r, g, b = n // 36, (n // 6) % 6, n % 6
    return _rgb_to_16(*(0 if v == 0 else 55 + 40 * v for v in (r, g, b)))


def _rgb_to_16(r: int, g: int, b: int) -> int:
    hi = max(r, g, b)
    if hi < 64:
        return 0
    base = (1 if r > hi // 2 else 0) | (2 if g > hi // 2 else 0) | (4 if b > hi // 2 else 0)
    return base + (8 if hi > 191 else 0)


class Terminal:
    """An xterm-like screen of ``cols`` x ``rows`` cells fed with raw output bytes.

    ``encoding`` is "utf-8" (one cell per character) or "cp437" (one cell per byte, IBMgraphics).
    ``sgr="nle"`` reads colour sequences as NLE's converter does (measured on it): only SGR 0,
    1/22, 7/27, 30-37, 39, 40-47, 49 count; bright colours (90-97, 100-107) are ignored; an
    extended colour (38 or 48) ends the sequence, so ``38;5;n`` leaves the colour as it was.
    The default, ``"xterm"``, shows what a real terminal showed (256-colour indices 0-15 are the
    16 colours, higher ones the nearest of them).
    ``chars``, ``colors``, ``background`` are numpy ``[rows, cols]`` views of the live screen.
    """

    def __init__(self, cols: int = COLS, rows: int = ROWS, encoding: str = "utf-8",
                 sgr: str = "xterm"):
        if encoding not in ("utf-8", "cp437"):
            raise ValueError(f"encoding {encoding!r}: use 'utf-8' or 'cp437'")
        if sgr not in ("xterm", "nle"):
            raise ValueError(f"sgr {sgr!r}: use 'xterm' or 'nle'")
        self.utf8 = encoding == "utf-8"
        self.nle_sgr = sgr == "nle"
        self._carry = b""
        self._alloc(cols, rows)
        self.reset()

    # ---- state -----------------------------------------------------------------------------
    def _alloc(self, cols: int, rows: int) -> None:
        self.W, self.H = int(cols), int(rows)
        n = self.W * self.H
        self._main = (bytearray(b" " * n), bytearray(n), bytearray(b"\xff" * n))
        self._alt = None
        self._bind(self._main)

    def _bind(self, bufs) -> None:
        self._ch, self._fg, self._bg = bufs
        self.chars = np.frombuffer(self._ch, np.uint8).reshape(self.H, self.W)
        self.colors = np.frombuffer(self._fg, np.int8).reshape(self.H, self.W)
        self.background = np.frombuffer(self._bg, np.int8).reshape(self.H, self.W)

    def reset(self) -> None:
        """Full reset (RIS): clear screen, home cursor, default pen, modes and charsets."""
        if self._alt is not None and self._ch is self._alt[0]:
            self._bind(self._main)
        self._clear_all(self._main)
        self.x = self.y = 0
        self.wrap_pending = False
        self.top, self.bot = 0, self.H - 1
        self.autowrap, self.origin, self.insert = True, False, False
        self.g = [False, False]  # G0, G1: True = DEC special graphics
        self.gl = 0
        self.tabs = set(range(8, self.W, 8))
        self._saved = None
        self._alt_saved = None
        self._set_pen(-1, -1, False, False)

    def _clear_all(self, bufs) -> None:
        ch, fg, bg = bufs
        n = len(ch)
        ch[:] = b" " * n
        fg[:] = bytes(n)
        bg[:] = b"\xff" * n

    def _set_pen(self, fg: int, bg: int, bold: bool, reverse: bool) -> None:
        self.pen_fg, self.pen_bg, self.bold, self.reverse = fg, bg, bold, reverse
        if fg < 0:
            self._pen_byte = None
            self._pen_table = _DEFAULT_FG_REV if reverse else _DEFAULT_FG
        else:
            code = (fg | 8) if (bold and fg < 8) else fg
            self._pen_byte = bytes([code + (16 if reverse else 0)])
            self._pen_table = None
        self._bg_byte = bytes([bg & 0xFF])

    @property
    def dec(self) -> bool:
        return self.g[self.gl]

    def cursor(self) -> tuple[int, int]:
        """(row, col) on the 24x80 crop, NLE style: 24 / 80 when outside it."""
        x = self.x + 1 if self.wrap_pending else self.x
        return min(self.y, ROWS), min(x, COLS)

    def resize(self, cols: int, rows: int) -> None:
        """Change the size keeping the top-left content of both screens (like resizing a
        terminal window); the cursor is clamped, margins and tab stops reset."""
        cols, rows = int(cols), int(rows)
        if (cols, rows) == (self.W, self.H):
            return
        W, H = self.W, self.H
        on_alt = self._alt is not None and self._ch is self._alt[0]
        old = [self._main] + ([self._alt] if self._alt is not None else [])
        h, w = min(rows, H), min(cols, W)
        new = []
        for bufs in old:
            nb = (bytearray(b" " * (cols * rows)), bytearray(cols * rows),
                  bytearray(b"\xff" * (cols * rows)))
            for src, dst in zip(bufs, nb):
                a = np.frombuffer(src, np.uint8).reshape(H, W)
                np.frombuffer(dst, np.uint8).reshape(rows, cols)[:h, :w] = a[:h, :w]
            new.append(nb)
        self.W, self.H = cols, rows
        self._main = new[0]
        self._alt = new[1] if len(new) > 1 else None
        self._bind(self._alt if on_alt else self._main)
        self.x, self.y = min(self.x, cols - 1), min(self.y, rows - 1)
        self.wrap_pending = False
        self.top, self.bot = 0, rows - 1
        self.tabs = set(range(8, cols, 8))

    # ---- feeding ---------------------------------------------------------------------------
    def feed(self, data: bytes) -> None:
        """Apply one chunk of terminal output."""
        if self._carry:
            data = self._carry + data
            self._carry = b""
        if self.utf8 and data and data[-1] >= 0x80:
            k = _utf8_incomplete_tail(data)
            if k:
                self._carry = data[-k:]
                data = data[:-k]
        W = self.W
        ch, fg, bg = self._ch, self._fg, self._bg
        for text, params, inter, final, einter, efinal, string, pending, _, ctl in _TOKEN.findall(data):
            if text:
                if self.utf8:
                    if text.isascii():
                        b = text.translate(charmaps.DEC_TABLE) if self.g[self.gl] else text
                    else:
                        s = text.decode("utf-8", "replace")
                        if self.g[self.gl]:
                            s = s.translate(_DEC_STR)
                        b = charmaps.fold_text(s)
                else:
                    b = text.translate(charmaps.DEC_CP437_TABLE if self.g[self.gl]
                                       else charmaps.CP437_TABLE)
                n = len(b)
                x = self.x
                if n < W - x and not self.wrap_pending and not self.insert:
                    p = self.y * W + x
                    ch[p:p + n] = b
                    fg[p:p + n] = (self._pen_byte * n) if self._pen_table is None \
                        else b.translate(self._pen_table)
                    bg[p:p + n] = self._bg_byte * n
                    self.x = x + n
                else:
                    self._print_slow(b)
            elif final:
                self._csi(params, inter, final)
                # CSI handlers may switch screens or resize nothing; rebind locals cheaply
                ch, fg, bg = self._ch, self._fg, self._bg
            elif ctl:
                c = ctl[0]
                if c == 0x0A or c == 0x0B or c == 0x0C:
                    self._linefeed()
                elif c == 0x0D:
                    self.x = 0
                    self.wrap_pending = False
                elif c == 0x08:
                    if self.wrap_pending:
                        self.wrap_pending = False
                    if self.x > 0:
                        self.x -= 1
                elif c == 0x0E:
                    self.gl = 1
                elif c == 0x0F:
                    self.gl = 0
                elif c == 0x09:
                    self._tab(1)
                # BEL, NUL, a lone ESC, other C0 controls: no effect on the screen
            elif efinal:
                self._esc(einter, efinal)
                ch, fg, bg = self._ch, self._fg, self._bg
            elif pending:
                m = _STRING_BODY.match(pending)
                if m:  # the body of a string sequence is ignored: carry only its opening
                    pending = m.group(1) + m.group(2)
                self._carry = pending[:_CARRY_LIMIT] + self._carry
            # string sequences (titles, DCS): ignored

    def _print_slow(self, b: bytes) -> None:
        """Text that wraps, fills the last column, or is inserted."""
        W = self.W
        while b:
            if self.wrap_pending:
                self.wrap_pending = False
                if self.autowrap:
                    self.x = 0
                    self._linefeed()
            x, y = self.x, self.y
            room = W - x
            if not self.autowrap and len(b) > room:
                # Without autowrap the last column is overwritten by each further character.
                b = b[:room - 1] + b[-1:]
            seg, b = b[:room], b[room:]
            n = len(seg)
            p = y * W + x
            if self.insert:
                self._shift_right(y, x, n)
            self._ch[p:p + n] = seg
            self._fg[p:p + n] = (self._pen_byte * n) if self._pen_table is None \
                else seg.translate(self._pen_table)
            self._bg[p:p + n] = self._bg_byte * n
            if x + n >= W:
                self.x = W - 1
                self.wrap_pending = self.autowrap
            else:
                self.x = x + n
            if not self.autowrap:
                break

    # ---- primitives ------------------------------------------------------------------------
    def _fill(self, start: int, end: int) -> None:
        """Erase cells [start, end) of the flat screen (blank, colour 0, current background)."""
        if end <= start:
            return
        n = end - start
        self._ch[start:end] = b" " * n
        self._fg[start:end] = bytes(n)
        self._bg[start:end] = self._bg_byte * n

    def _scroll_up(self, top: int, bot: int, n: int) -> None:
        W = self.W
        n = min(n, bot - top + 1)
        if n <= 0:
            return
        s, e, k = top * W, (bot + 1) * W, n * W
        for buf in (self._ch, self._fg, self._bg):
            buf[s:e - k] = buf[s + k:e]
        self._fill(e - k, e)

    def _scroll_down(self, top: int, bot: int, n: int) -> None:
        W = self.W
        n = min(n, bot - top + 1)
        if n <= 0:
            return
        s, e, k = top * W, (bot + 1) * W, n * W
        for buf in (self._ch, self._fg, self._bg):
            buf[s + k:e] = buf[s:e - k]
        self._fill(s, s + k)

    def _linefeed(self) -> None:
        self.wrap_pending = False
        if self.y == self.bot:
            self._scroll_up(self.top, self.bot, 1)
        elif self.y < self.H - 1:
            self.y += 1

    def _reverse_index(self) -> None:
        self.wrap_pending = False
        if self.y == self.top:
            self._scroll_down(self.top, self.bot, 1)
        elif self.y > 0:
            self.y -= 1

    def _tab(self, n: int) -> None:
        self.wrap_pending = False
        x = self.x
        for _ in range(n):
            x = min((t for t in self.tabs if t > x), default=self.W - 1)
        self.x = min(x, self.W - 1)

    def _shift_right(self, y: int, x: int, n: int) -> None:
        W = self.W
        n = min(n, W - x)
        s, e = y * W + x, (y + 1) * W
        for buf in (self._ch, self._fg, self._bg):
            buf[s + n:e] = buf[s:e - n]
        self._fill(s, s + n)

    def _goto(self, row: int, col: int) -> None:
        """Absolute move, 0-based; rows relative to the scroll region in origin mode."""
        if self.origin:
            row = min(max(row + self.top, self.top), self.bot)
        self.y = min(max(row, 0), self.H - 1)
        self.x = min(max(col, 0), self.W - 1)
        self.wrap_pending = False

    def _save(self) -> tuple:
        return (self.x, self.y, self.pen_fg, self.pen_bg, self.bold, self.reverse,
                tuple(self.g), self.gl, self.origin, self.wrap_pending)

    def _restore(self, s) -> None:
        if s is None:
            self.x = self.y = 0
            self.wrap_pending = False
            self._set_pen(-1, -1, False, False)
            self.origin = False
            return
        x, y, fgc, bgc, bold, rev, g, gl, origin, wp = s
        self.x, self.y = min(x, self.W - 1), min(y, self.H - 1)
        self._set_pen(fgc, bgc, bold, rev)
        self.g, self.gl, self.origin, self.wrap_pending = list(g), gl, origin, wp

    def _use_alt(self, on: bool, clear: bool) -> None:
        if on:
            if self._alt is None:
                n = self.W * self.H
                self._alt = (bytearray(b" " * n), bytearray(n), bytearray(b"\xff" * n))
            if self._ch is not self._alt[0]:
                self._bind(self._alt)
            if clear:
                self._clear_all(self._alt)
        elif self._alt is not None and self._ch is self._alt[0]:
            self._bind(self._main)

    # ---- escape sequences ------------------------------------------------------------------
    def _esc(self, inter: bytes, final: bytes) -> None:
        f = final[0]
        if inter:
            i = inter[0]
            if i == 0x28 or i == 0x29:  # ESC ( F / ESC ) F: designate G0 / G1
                self.g[i - 0x28] = f == 0x30  # '0' = DEC special graphics; anything else text
            elif i == 0x23 and f == 0x38:  # ESC # 8 DECALN
                n = self.W * self.H
                self._ch[:] = b"E" * n
                self._fg[:] = bytes([7]) * n
                self._bg[:] = b"\xff" * n
            return
        if f == 0x37:      # ESC 7 DECSC
            self._saved = self._save()
        elif f == 0x38:    # ESC 8 DECRC
            self._restore(self._saved)
        elif f == 0x44:    # ESC D IND
            self._linefeed()
        elif f == 0x45:    # ESC E NEL
            self.x = 0
            self._linefeed()
        elif f == 0x4D:    # ESC M RI
            self._reverse_index()
        elif f == 0x48:    # ESC H HTS
            self.tabs.add(self.x)
        elif f == 0x63:    # ESC c RIS
            self.reset()
        # ESC = / ESC > keypad modes, ESC N / O single shifts, others: no effect on the screen

    def _csi(self, params: bytes, inter: bytes, final: bytes) -> None:
        f = final[0]
        private = params[:1] in (b"?", b">", b"=", b"<")
        if private:
            params = params[1:]
        if params:
            try:
                args = [int(p) if p else 0 for p in params.replace(b":", b";").split(b";")]
            except ValueError:
                return
        else:
            args = []
        a0 = args[0] if args else 0
        n1 = a0 or 1
        if inter:
            if inter == b"!" and f == 0x70:  # CSI ! p DECSTR soft reset
                self.insert = self.origin = False
                self.autowrap = True
                self.top, self.bot = 0, self.H - 1
                self.g, self.gl = [False, False], 0
                self._set_pen(-1, -1, False, False)
            return
        if private:
            if f == 0x68 or f == 0x6C:
                self._decmode(args, f == 0x68)
            return
        if f == 0x6D:  # m SGR
            self._sgr(args)
        elif f == 0x48 or f == 0x66:  # H f CUP
            self._goto((a0 or 1) - 1, (args[1] or 1) - 1 if len(args) > 1 else 0)
        elif f == 0x4B:  # K EL
            W, p = self.W, self.y * self.W
            if a0 == 0:
                self._fill(p + self.x, p + W)
            elif a0 == 1:
                self._fill(p, p + self.x + 1)
            elif a0 == 2:
                self._fill(p, p + W)
            self.wrap_pending = False
        elif f == 0x4A:  # J ED
            W, p = self.W, self.y * self.W + self.x
            if a0 == 0:
                self._fill(p, self.W * self.H)
            elif a0 == 1:
                self._fill(0, p + 1)
            elif a0 == 2 or a0 == 3:
                self._fill(0, self.W * self.H)
            self.wrap_pending = False
        elif f == 0x41:  # A CUU
            lim = self.top if self.y >= self.top else 0
            self.y = max(self.y - n1, lim)
            self.wrap_pending = False
        elif f == 0x42 or f == 0x65:  # B CUD, e VPR
            lim = self.bot if self.y <= self.bot else self.H - 1
            self.y = min(self.y + n1, lim)
            self.wrap_pending = False
        elif f == 0x43 or f == 0x61:  # C CUF, a HPR
            self.x = min(self.x + n1, self.W - 1)
            self.wrap_pending = False
        elif f == 0x44:  # D CUB
            self.x = max(self.x - n1, 0)
            self.wrap_pending = False
        elif f == 0x45:  # E CNL
            self.x = 0
            self._csi(params, b"", b"B")
        elif f == 0x46:  # F CPL
            self.x = 0
            self._csi(params, b"", b"A")
        elif f == 0x47 or f == 0x60:  # G CHA, ` HPA
            self.x = min(n1 - 1, self.W - 1)
            self.wrap_pending = False
        elif f == 0x64:  # d VPA
            self._goto(n1 - 1, self.x)
        elif f == 0x72:  # r DECSTBM
            top = n1 - 1
            bot = (args[1] if len(args) > 1 and args[1] else self.H) - 1
            bot = min(bot, self.H - 1)
            if top < bot:
                self.top, self.bot = top, bot
                self._goto(0, 0)
        elif f == 0x58:  # X ECH
            p = self.y * self.W + self.x
            self._fill(p, p + min(n1, self.W - self.x))
            self.wrap_pending = False
        elif f == 0x50:  # P DCH
            W, y, x = self.W, self.y, self.x
            n = min(n1, W - x)
            s, e = y * W + x, (y + 1) * W
            for buf in (self._ch, self._fg, self._bg):
                buf[s:e - n] = buf[s + n:e]
            self._fill(e - n, e)
            self.wrap_pending = False
        elif f == 0x40:  # @ ICH
            self._shift_right(self.y, self.x, n1)
            self.wrap_pending = False
        elif f == 0x4C:  # L IL
            if self.top <= self.y <= self.bot:
                self._scroll_down(self.y, self.bot, n1)
                self.x = 0
                self.wrap_pending = False
        elif f == 0x4D:  # M DL
            if self.top <= self.y <= self.bot:
                self._scroll_up(self.y, self.bot, n1)
                self.x = 0
                self.wrap_pending = False
        elif f == 0x53:  # S SU
            self._scroll_up(self.top, self.bot, n1)
        elif f == 0x54:  # T SD
            if len(args) <= 1:
                self._scroll_down(self.top, self.bot, n1)
        elif f == 0x62:  # b REP: repeat the preceding character
            if self.x > 0 or self.wrap_pending:
                x = self.x if self.wrap_pending else self.x - 1
                c = self._ch[self.y * self.W + x]
                self._print_slow(bytes([c]) * min(n1, self.W * self.H))
        elif f == 0x49:  # I CHT
            self._tab(n1)
        elif f == 0x5A:  # Z CBT
            x = self.x
            for _ in range(n1):
                x = max((t for t in self.tabs if t < x), default=0)
            self.x = x
            self.wrap_pending = False
        elif f == 0x67:  # g TBC
            if a0 == 0:
                self.tabs.discard(self.x)
            elif a0 == 3:
                self.tabs.clear()
        elif f == 0x68 or f == 0x6C:  # h l SM RM
            if 4 in args:
                self.insert = f == 0x68
        elif f == 0x73 and not args:  # s SCOSC
            self._saved = self._save()
        elif f == 0x75:  # u SCORC
            self._restore(self._saved)
        # n DSR, c DA, t XTWINOPS, z (NetHack's vt_tiledata), others: no effect on the screen

    def _decmode(self, args: list[int], on: bool) -> None:
        for m in args:
            if m == 7:
                self.autowrap = on
                if not on:
                    self.wrap_pending = False
            elif m == 6:
                self.origin = on
                self._goto(0, 0)
            elif m == 1049:
                if on:
                    self._alt_saved = self._save()
                    self._use_alt(True, True)
                else:
                    self._use_alt(False, False)
                    self._restore(self._alt_saved)
            elif m == 47 or m == 1047:
                self._use_alt(on, m == 1047 and on)
            elif m == 1048:
                if on:
                    self._alt_saved = self._save()
                else:
                    self._restore(self._alt_saved)

    def _sgr(self, args: list[int]) -> None:
        fgc, bgc, bold, rev = self.pen_fg, self.pen_bg, self.bold, self.reverse
        if not args:
            args = [0]
        if self.nle_sgr:
            for a in args:
                if a == 0:
                    fgc, bgc, bold, rev = -1, -1, False, False
                elif a == 1 or a == 22:
                    bold = a == 1
                elif a == 7 or a == 27:
                    rev = a == 7
                elif 30 <= a <= 37:
                    fgc = a - 30
                elif 40 <= a <= 47:
                    bgc = a - 40
                elif a == 39:
                    fgc = -1
                elif a == 49:
                    bgc = -1
                elif a == 38 or a == 48:
                    break  # NLE stops reading the sequence at an extended colour
            self._set_pen(fgc, bgc, bold, rev)
            return
        i, n = 0, len(args)
        while i < n:
            a = args[i]
            if a == 0:
                fgc, bgc, bold, rev = -1, -1, False, False
            elif a == 1:
                bold = True
            elif a == 22 or a == 21:
                bold = False
            elif a == 7:
                rev = True
            elif a == 27:
                rev = False
            elif 30 <= a <= 37:
                fgc = a - 30
            elif a == 39:
                fgc = -1
            elif 40 <= a <= 47:
                bgc = a - 40
            elif a == 49:
                bgc = -1
            elif 90 <= a <= 97:
                fgc = a - 90 + 8
            elif 100 <= a <= 107:
                bgc = a - 100 + 8
            elif a == 38 or a == 48:
                c = None
                if i + 2 < n and args[i + 1] == 5:
                    c = _xterm256_to_16(args[i + 2] & 0xFF)
                    i += 2
                elif i + 4 < n and args[i + 1] == 2:
                    c = _rgb_to_16(args[i + 2], args[i + 3], args[i + 4])
                    i += 4
                if c is not None:
                    if a == 38:
                        fgc = c
                    else:
                        bgc = c
            # 2 dim, 3 italic, 4 underline, 5 blink, 8 invisible, 9 strike and their resets:
            # not represented
            i += 1
        self._set_pen(fgc, bgc, bold, rev)


# DEC mode applied to decoded text (a UTF-8 file can still shift into DEC graphics).
_DEC_STR = {k: v for k, v in charmaps.DEC_TO_ASCII.items()}


# ---- geometry ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Geometry:
    """What a part file needs its terminal to be: the size it addresses and its text encoding."""

    cols: int
    rows: int
    encoding: str  # "utf-8" or "cp437"
    addressed_cols: int = 0
    addressed_rows: int = 0


def _numba_available() -> bool:
    return importlib.util.find_spec("numba") is not None


def _geometry(max_r: int, max_c: int, utf8: bool) -> Geometry:
    rows = min(max(ROWS, max_r), MAX_ROWS)
    cols = min(max(COLS, max_c), MAX_COLS)
    return Geometry(cols, rows, "utf-8" if utf8 else "cp437", max_c, max_r)


class _Scanner:
    """Streaming geometry scan over blocks (compiled, or the regex reference)."""

    def __init__(self, extent: bool, compiled: bool):
        self.extent, self.compiled = extent, compiled
        if compiled:
            from . import _kernel as k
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
    geo, _, err = _scan(path, version, max_record_bytes, text_extent, compiled, 0, 0)
    if err is not None:
        raise err
    return geo


def _scan(path, version, max_record_bytes, text_extent, compiled, keep_bytes, part, info_out=None):
    """(Geometry, the blocks when they fit in keep_bytes else None, TtyrecError or None).

    On damage the geometry is that of the records before it, so they can still be decoded.
    The file's TtyrecInfo is appended to ``info_out`` when given."""
    if compiled is None:
        compiled = _numba_available()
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


# ---- batches -------------------------------------------------------------------------------------

KEY_DTYPE = np.dtype([("frame", np.int64), ("key", np.uint8), ("timestamp", np.float64),
                      ("score", np.int32)])
SCORE_DTYPE = np.dtype([("frame", np.int64), ("score", np.int32), ("timestamp", np.float64)])


@dataclass
class FrameBatch:
    """Up to ``batch_size`` consecutive frames of one game, starting at global frame ``start``.

    Per-frame arrays (length n): ``tty_chars [n,24,80] uint8``, ``tty_colors [n,24,80] int8``,
    ``tty_cursor [n,2] uint8``, ``timestamp [n] float64``, ``action [n] int16`` (-1: no key),
    ``score [n] int32`` (-1: unknown), ``part [n] int16``, ``tty_background [n,24,80] int8`` or
    None. Events: ``keys`` (KEY_DTYPE: global frame index, key byte, time, and the last score
    logged before the key or -1; frame -1 = pressed before the first frame) and ``scores``
    (SCORE_DTYPE), those belonging to frames of this batch (events before the first frame come
    with the first batch).
    """

    start: int
    tty_chars: np.ndarray
    tty_colors: np.ndarray
    tty_cursor: np.ndarray
    timestamp: np.ndarray
    action: np.ndarray
    score: np.ndarray
    part: np.ndarray
    keys: np.ndarray
    scores: np.ndarray
    tty_background: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.timestamp)

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-frame arrays by name (what a writer appends as steps)."""
        d = {"tty_chars": self.tty_chars, "tty_colors": self.tty_colors,
             "tty_cursor": self.tty_cursor, "timestamp": self.timestamp,
             "action": self.action, "score": self.score, "part": self.part}
        if self.tty_background is not None:
            d["tty_background"] = self.tty_background
        return d

    def by_keypress(self) -> dict[str, np.ndarray]:
        """One row per logged key (NLE's dataset view of v2/v3 files): the frame on screen when
        the key was pressed, the key as ``action``, the key record's ``timestamp`` and the last
        score logged before the key (NLE's ``scores``). Keys pressed before the first frame are
        left out."""
        k = self.keys[self.keys["frame"] >= 0]
        i = k["frame"] - self.start
        d = {"tty_chars": self.tty_chars[i], "tty_colors": self.tty_colors[i],
             "tty_cursor": self.tty_cursor[i], "timestamp": k["timestamp"].copy(),
             "action": k["key"].astype(np.int16), "score": k["score"].copy(),
             "frame": k["frame"].copy(), "part": self.part[i]}
        if self.tty_background is not None:
            d["tty_background"] = self.tty_background[i]
        return d


class _PyEngine:
    """The reference engine: the pure-Python Terminal."""

    name = "python"

    def __init__(self, geo: Geometry, sgr: str):
        self.term = Terminal(geo.cols, geo.rows, geo.encoding, sgr)

    def resize(self, geo: Geometry) -> None:
        self.term.resize(geo.cols, geo.rows)
        self.term.utf8 = geo.encoding == "utf-8"

    def run(self, buf: bytes, starts, ends, chars, colors, bg, cursor, k0: int) -> None:
        term = self.term
        feed = term.feed
        for j, (a, b) in enumerate(zip(starts.tolist(), ends.tolist())):
            feed(buf[a:b])
            k = k0 + j
            chars[k] = term.chars[:ROWS, :COLS]
            colors[k] = term.colors[:ROWS, :COLS]
            if bg is not None:
                bg[k] = term.background[:ROWS, :COLS]
            cursor[k] = term.cursor()


class _NumbaEngine:
    """The compiled engine (``_kernel``): same semantics, one call per block of records."""

    name = "numba"

    def __init__(self, geo: Geometry, sgr: str):
        from . import _kernel
        self.k = _kernel
        self.scr, self.st = _kernel.new_state(geo.cols, geo.rows, geo.encoding == "utf-8",
                                              sgr == "nle")
        self._no_bg = np.empty((0, ROWS, COLS), np.uint8)

    def resize(self, geo: Geometry) -> None:
        k = self.k
        H, W = self.scr.shape[2], self.scr.shape[3]
        if (geo.cols, geo.rows) != (W, H):
            self.scr, self.st = k.resized(self.scr, self.st, geo.cols, geo.rows)
        self.st[k.UTF8] = 1 if geo.encoding == "utf-8" else 0

    def run(self, buf: bytes, starts, ends, chars, colors, bg, cursor, k0: int) -> None:
        k = self.k
        want_bg = bg is not None
        k.run(self.scr, self.st, np.frombuffer(buf, np.uint8), starts, ends, k.TABLES, chars,
              colors.view(np.uint8), bg.view(np.uint8) if want_bg else self._no_bg, cursor, k0,
              want_bg)


ENGINES = ("auto", "numba", "python")


def _engine_class(engine: str):
    if engine not in ENGINES:
        raise ValueError(f"engine {engine!r}: choose one of {ENGINES}")
    if engine == "python" or (engine == "auto" and not _numba_available()):
        return _PyEngine
    return _NumbaEngine


class _Batch:
    """The batch being filled."""

    def __init__(self, start: int, B: int, background: bool):
        self.start, self.B = start, B
        self.chars = np.empty((B, ROWS, COLS), np.uint8)
        self.colors = np.empty((B, ROWS, COLS), np.int8)
        self.bg = np.empty((B, ROWS, COLS), np.int8) if background else None
        self.cursor = np.empty((B, 2), np.uint8)
        self.ts = np.empty(B, np.float64)
        self.action = np.full(B, -1, np.int16)
        self.score = np.full(B, -1, np.int32)
        self.part = np.empty(B, np.int16)
        self.keys: list[np.ndarray] = []
        self.scores: list[np.ndarray] = []
        self.n = 0

    def events(self) -> bool:
        return bool(self.keys or self.scores)

    def result(self) -> FrameBatch:
        n = self.n
        keys = np.concatenate(self.keys) if self.keys else np.zeros(0, KEY_DTYPE)
        scores = np.concatenate(self.scores) if self.scores else np.zeros(0, SCORE_DTYPE)
        return FrameBatch(self.start, self.chars[:n], self.colors[:n], self.cursor[:n],
                          self.ts[:n], self.action[:n], self.score[:n], self.part[:n], keys, scores,
                          None if self.bg is None else self.bg[:n])


DEFAULT_REPLAY_BYTES = 32 << 20


def decode(paths, batch_size: int = 1024, background: bool = False, version: int | None = None,
           max_record_bytes: int = MAX_RECORD_BYTES,
           geometry: Geometry | Sequence[Geometry] | None = None, sgr: str = "xterm",
           engine: str = "auto", replay_bytes: int = DEFAULT_REPLAY_BYTES,
           info_out: list | None = None) -> Iterator[FrameBatch]:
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
    make = _engine_class(engine)
    compiled = make is _NumbaEngine

    def parts():
        for i, p in enumerate(paths):
            if geometry is not None:
                yield geometry[i], iter_blocks(p, version, max_record_bytes, info_out, i)
                continue
            geo, kept, err = _scan(p, version, max_record_bytes, None, compiled, replay_bytes, i,
                                   info_out)
            if kept is None:
                yield geo, iter_blocks(p, version, max_record_bytes, None, i)
            else:
                yield geo, _replay(kept, err)

    return _decode_parts(parts(), batch_size, background, sgr, make)


def _replay(blocks: list, err):
    yield from blocks
    if err is not None:
        raise err


def decode_records(parts: Iterable[tuple[Geometry, Iterable[tuple]]], batch_size: int = 1024,
                   background: bool = False, sgr: str = "xterm",
                   engine: str = "auto") -> Iterator[FrameBatch]:
    """Decode record streams that did not come from files: ``parts`` yields
    ``(Geometry, iterable of (sec, usec, channel, data))``, one per part."""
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
    return _decode_parts(gen, batch_size, background, sgr, _engine_class(engine))


def _block_of(rows: list, part: int) -> RecordBlock:
    lens = np.array([len(r[3]) for r in rows], np.int64)
    end = np.cumsum(lens)
    return RecordBlock(np.array([r[0] for r in rows], np.int64), np.array([r[1] for r in rows], np.int64),
                       np.array([r[2] for r in rows], np.uint8), end - lens, end,
                       b"".join(r[3] for r in rows), 0, 0, part)


def _decode_parts(parts, batch_size: int, background: bool, sgr: str, make) -> Iterator[FrameBatch]:
    if batch_size < 1:
        raise ValueError("batch_size must be >= 1")
    B = int(batch_size)
    bt = _Batch(0, B, background)
    eng = None
    frames = 0          # frames decoded so far (global index of the next one)
    last_score = -1
    try:
        for geo, blocks in parts:
            if eng is None:
                eng = make(geo, sgr)
            else:
                eng.resize(geo)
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
                    take = min(B - bt.n, nf - pos)
                    if take > 0:
                        sel = recs[pos:pos + take]
                        i0 = bt.n
                        eng.run(blk.buf, blk.start[sel], blk.end[sel], bt.chars, bt.colors, bt.bg,
                                bt.cursor, i0)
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
                        bt = _Batch(frames, B, background)
                        continue
                    break
    except TtyrecError as e:
        e.frames = frames
        if bt.n or bt.events():
            yield bt.result()
        raise
    if bt.n or bt.events():
        yield bt.result()
