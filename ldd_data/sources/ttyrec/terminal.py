"""The reference terminal emulator: an xterm-like screen fed with raw ttyrec output bytes.

Pure Python and readable: a compiled regex cuts a record into tokens, text runs are single slice
writes into flat ``bytearray`` screens. It is the reference of the compiled engine (``_kernel``,
the same state machine in Numba) and the fallback without Numba; tests require identical frames
from both. ``decoder`` drives either over a recording (and documents what the arrays mean).

Why one file of ~600 lines: :class:`Terminal` is one state machine whose handlers (printing,
cursor moves, CSI / ESC sequences, modes, SGR) all read and write the same screen and cursor
state; split across modules it would read worse, and ``_kernel`` mirrors it function for function.
"""
from __future__ import annotations

import re

import numpy as np

from ..tty import COLS, ROWS
from . import charmaps

__all__ = ["Terminal"]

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
    re.DOTALL,
)
_STRING_BODY = re.compile(rb"(\x1b[\]P_^X])[^\x07\x1b]*(\x1b?)\Z", re.DOTALL)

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
        for text, params, inter, final, einter, efinal, _string, pending, _, ctl in _TOKEN.findall(data):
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

    def _scroll(self, top: int, bot: int, n: int) -> None:
        """Scroll rows ``top..bot`` by ``n`` lines: up (rows move to lower numbers) for ``n > 0``, down
        for ``n < 0``; the rows uncovered are blanked."""
        W = self.W
        lines = min(abs(n), bot - top + 1)
        if lines <= 0:
            return
        s, e, k = top * W, (bot + 1) * W, lines * W
        for buf in (self._ch, self._fg, self._bg):
            if n > 0:
                buf[s:e - k] = buf[s + k:e]
            else:
                buf[s + k:e] = buf[s:e - k]
        if n > 0:
            self._fill(e - k, e)
        else:
            self._fill(s, s + k)

    def _linefeed(self) -> None:
        self.wrap_pending = False
        if self.y == self.bot:
            self._scroll(self.top, self.bot, 1)
        elif self.y < self.H - 1:
            self.y += 1

    def _reverse_index(self) -> None:
        self.wrap_pending = False
        if self.y == self.top:
            self._scroll(self.top, self.bot, -1)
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
                self._scroll(self.y, self.bot, -n1)
                self.x = 0
                self.wrap_pending = False
        elif f == 0x4D:  # M DL
            if self.top <= self.y <= self.bot:
                self._scroll(self.y, self.bot, n1)
                self.x = 0
                self.wrap_pending = False
        elif f == 0x53:  # S SU
            self._scroll(self.top, self.bot, n1)
        elif f == 0x54:  # T SD
            if len(args) <= 1:
                self._scroll(self.top, self.bot, -n1)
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
