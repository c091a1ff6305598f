"""The compiled engine: the emulator of ``terminal.Terminal`` as a byte-level state machine in Numba.

Why one file of ~850 lines: it is one state machine (``feed``) whose helpers Numba compiles and
inlines together; they share the state-vector layout below, and the file mirrors
``terminal.Terminal`` function for function, which is how a reader checks one against the other.
The geometry scan, a separate machine, is in ``_scan_kernel``; the compiled parser of record
headers (``parse_records``, used by ``container``) is at the end.

Why: the pure-Python emulator pays per escape sequence (a NetHack frame has 30 or more), which
keeps it below NLE's C converter. The same semantics compiled by Numba run a whole batch of
records per call, so Python only pays per batch. ``terminal.Terminal`` stays the reference: the
tests require both engines to produce identical frames.

Layout (chosen for speed: Numba reference-counts every array passed to a call, so the state is
two arrays): ``scr`` uint8 ``[2 screens, 3 planes (char, colour, background), rows, cols]`` and
``st`` int64 holding the scalar state, then the CSI parameters, then the tab stops. Printable
ASCII runs take a call-free fast path.

Parser: the classic DEC/xterm state machine, with the conventions of the reference tokenizer: a
byte that cannot continue a sequence abandons it and is then read on its own; string sequences
(OSC, DCS, APC, PM, SOS) are skipped up to BEL, ST or the next ESC; malformed UTF-8 becomes one
U+FFFD per maximal invalid subpart (Python's ``errors="replace"``).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from . import charmaps

# ---- state vector layout -------------------------------------------------------------------------
X, Y, WP, TOP, BOT, AUTOWRAP, ORIGIN, INSERT, G0, G1, GL, PFG, PBG, BOLD, REV, SCR = range(16)
SAVED = 16           # 1 + 11 fields: valid, x, y, fg, bg, bold, rev, g0, g1, gl, origin, wp
ALTSAVED = 28        # same layout
PSTATE, NPAR, PRIV, INTER0, NINTER, PBAD, PANY, PCUR = 40, 41, 42, 43, 44, 45, 46, 47
UNEED, UCP, ULO, UHI = 48, 49, 50, 51
UTF8, NLESGR = 52, 53
PAR = 56             # MAXPAR CSI parameters
MAXPAR = 32
TAB = PAR + MAXPAR   # one entry per column: 1 = tab stop

GROUND, ESC, ESC_INTER, CSI, STRING, STRING_ESC = 0, 1, 2, 3, 4, 5
SAT = 1 << 30  # numeric parameters saturate here (the reference clamps them anyway)
SUB = charmaps.SUBSTITUTE
T_DEC, T_CP, T_DECCP, T_UNI = 0, 256, 512, 768  # offsets in the table array


def tables() -> np.ndarray:
    """DEC, CP437, DEC-in-CP437 byte tables and the 64K Unicode fold table, in one array."""
    uni = np.full(65536, SUB, np.uint8)
    uni[:256] = np.arange(256, dtype=np.uint8)
    for cp, b in charmaps.UNICODE_TO_ASCII.items():
        if cp < 65536:
            uni[cp] = b
    return np.concatenate([np.frombuffer(charmaps.DEC_TABLE, np.uint8),
                           np.frombuffer(charmaps.CP437_TABLE, np.uint8),
                           np.frombuffer(charmaps.DEC_CP437_TABLE, np.uint8), uni])


TABLES = tables()


def new_state(cols: int, rows: int, utf8: bool, nle_sgr: bool):
    scr = np.zeros((2, 3, rows, cols), np.uint8)
    scr[:, 0] = 0x20
    scr[:, 2] = 0xFF
    st = np.zeros(TAB + cols, np.int64)
    st[TAB + 8:TAB + cols:8] = 1
    st[BOT] = rows - 1
    st[AUTOWRAP] = 1
    st[PFG] = st[PBG] = -1
    st[UTF8] = 1 if utf8 else 0
    st[NLESGR] = 1 if nle_sgr else 0
    return scr, st


def resized(scr: np.ndarray, st: np.ndarray, cols: int, rows: int):
    """The state for a new size: content kept top-left, cursor clamped, margins and tabs reset."""
    H, W = scr.shape[2], scr.shape[3]
    nscr, nst = new_state(cols, rows, True, False)
    h, w = min(H, rows), min(W, cols)
    nscr[:, :, :h, :w] = scr[:, :, :h, :w]
    nst[:TAB] = st[:TAB]
    nst[X] = min(st[X], cols - 1)
    nst[Y] = min(st[Y], rows - 1)
    nst[WP] = 0
    nst[TOP], nst[BOT] = 0, rows - 1
    return nscr, nst


# ---- primitives ----------------------------------------------------------------------------------

@njit(inline="always")
def _fill(scr, s, y, x0, x1, pbg):
    for x in range(x0, x1):
        scr[s, 0, y, x] = 0x20
        scr[s, 1, y, x] = 0
        scr[s, 2, y, x] = pbg


@njit
def _fill_rows(scr, s, y0, y1, pbg):
    W = scr.shape[3]
    for y in range(y0, y1):
        _fill(scr, s, y, 0, W, pbg)


@njit
def _scroll_up(scr, s, top, bot, n, pbg):
    n = min(n, bot - top + 1)
    if n <= 0:
        return
    W = scr.shape[3]
    for p in range(3):
        for y in range(top, bot + 1 - n):
            for x in range(W):
                scr[s, p, y, x] = scr[s, p, y + n, x]
    _fill_rows(scr, s, bot + 1 - n, bot + 1, pbg)


@njit
def _scroll_down(scr, s, top, bot, n, pbg):
    n = min(n, bot - top + 1)
    if n <= 0:
        return
    W = scr.shape[3]
    for p in range(3):
        for y in range(bot, top + n - 1, -1):
            for x in range(W):
                scr[s, p, y, x] = scr[s, p, y - n, x]
    _fill_rows(scr, s, top, top + n, pbg)


@njit
def _linefeed(scr, st):
    st[WP] = 0
    if st[Y] == st[BOT]:
        _scroll_up(scr, st[SCR], st[TOP], st[BOT], 1, st[PBG] & 0xFF)
    elif st[Y] < scr.shape[2] - 1:
        st[Y] += 1


@njit
def _shift_right(scr, st, y, x, n):
    W = scr.shape[3]
    s = st[SCR]
    n = min(n, W - x)
    for p in range(3):
        for i in range(W - 1, x + n - 1, -1):
            scr[s, p, y, i] = scr[s, p, y, i - n]
    _fill(scr, s, y, x, x + n, st[PBG] & 0xFF)


@njit
def _goto(st, H, W, row, col):
    if st[ORIGIN]:
        row = min(max(row + st[TOP], st[TOP]), st[BOT])
    st[Y] = min(max(row, 0), H - 1)
    st[X] = min(max(col, 0), W - 1)
    st[WP] = 0


@njit
def _put(scr, st, c):
    """Print one stored byte at the cursor (the general path: wrap, insert mode)."""
    W = scr.shape[3]
    if st[WP]:
        st[WP] = 0
        if st[AUTOWRAP]:
            st[X] = 0
            _linefeed(scr, st)
    x, y, s = st[X], st[Y], st[SCR]
    if st[INSERT]:
        _shift_right(scr, st, y, x, 1)
    scr[s, 0, y, x] = c
    rev = 16 if st[REV] else 0
    if st[PFG] < 0:
        col = (0 if c == 0x20 else 7) + rev
    else:
        f = st[PFG]
        if st[BOLD] and f < 8:
            f = f | 8
        col = f + rev
    scr[s, 1, y, x] = col
    scr[s, 2, y, x] = st[PBG] & 0xFF
    if x + 1 >= W:
        st[X] = W - 1
        st[WP] = st[AUTOWRAP]
    else:
        st[X] = x + 1


@njit
def _emit_cp(scr, st, cp, tb):
    if cp < 128 and st[G0 + st[GL]]:
        b = tb[T_DEC + cp]
    elif cp < 65536:
        b = tb[T_UNI + cp]
    else:
        b = SUB
    _put(scr, st, b)


@njit
def _save(st, base):
    st[base] = 1
    st[base + 1] = st[X]
    st[base + 2] = st[Y]
    st[base + 3] = st[PFG]
    st[base + 4] = st[PBG]
    st[base + 5] = st[BOLD]
    st[base + 6] = st[REV]
    st[base + 7] = st[G0]
    st[base + 8] = st[G1]
    st[base + 9] = st[GL]
    st[base + 10] = st[ORIGIN]
    st[base + 11] = st[WP]


@njit
def _restore(st, base, H, W):
    if st[base] == 0:
        st[X] = 0
        st[Y] = 0
        st[WP] = 0
        st[PFG] = -1
        st[PBG] = -1
        st[BOLD] = 0
        st[REV] = 0
        st[ORIGIN] = 0
        return
    st[X] = min(st[base + 1], W - 1)
    st[Y] = min(st[base + 2], H - 1)
    st[PFG] = st[base + 3]
    st[PBG] = st[base + 4]
    st[BOLD] = st[base + 5]
    st[REV] = st[base + 6]
    st[G0] = st[base + 7]
    st[G1] = st[base + 8]
    st[GL] = st[base + 9]
    st[ORIGIN] = st[base + 10]
    st[WP] = st[base + 11]


@njit
def _clear_screen(scr, s):
    for y in range(scr.shape[2]):
        for x in range(scr.shape[3]):
            scr[s, 0, y, x] = 0x20
            scr[s, 1, y, x] = 0
            scr[s, 2, y, x] = 0xFF


@njit
def _reset(scr, st):
    H, W = scr.shape[2], scr.shape[3]
    st[SCR] = 0
    _clear_screen(scr, 0)
    st[X] = 0
    st[Y] = 0
    st[WP] = 0
    st[TOP] = 0
    st[BOT] = H - 1
    st[AUTOWRAP] = 1
    st[ORIGIN] = 0
    st[INSERT] = 0
    st[G0] = 0
    st[G1] = 0
    st[GL] = 0
    for i in range(W):
        st[TAB + i] = 1 if (i % 8 == 0 and i > 0) else 0
    st[SAVED] = 0
    st[ALTSAVED] = 0
    st[PFG] = -1
    st[PBG] = -1
    st[BOLD] = 0
    st[REV] = 0


@njit
def _rgb16(r, g, b):
    hi = max(r, max(g, b))
    if hi < 64:
        return 0
    h = hi // 2
    base = (1 if r > h else 0) | (2 if g > h else 0) | (4 if b > h else 0)
    return base + (8 if hi > 191 else 0)


@njit
def _xterm256(n):
    if n < 16:
        return n
    if n >= 232:
        g = (n - 232) * 10 + 8
        if g < 48:
            return 0
        if g < 128:
            return 8
        if g < 200:
            return 7
        return 15
    n -= 16
    r, g, b = n // 36, (n // 6) % 6, n % 6
    r = 0 if r == 0 else 55 + 40 * r
    g = 0 if g == 0 else 55 + 40 * g
    b = 0 if b == 0 else 55 + 40 * b
    return _rgb16(r, g, b)


@njit(inline="always")
def _sgr(st, n):
    fgc, bgc, bold, rev = st[PFG], st[PBG], st[BOLD], st[REV]
    if n == 0:
        st[PAR] = 0
        n = 1
    if st[NLESGR]:
        for i in range(n):
            a = st[PAR + i]
            if a == 0:
                fgc, bgc, bold, rev = -1, -1, 0, 0
            elif a == 1 or a == 22:
                bold = 1 if a == 1 else 0
            elif a == 7 or a == 27:
                rev = 1 if a == 7 else 0
            elif 30 <= a <= 37:
                fgc = a - 30
            elif 40 <= a <= 47:
                bgc = a - 40
            elif a == 39:
                fgc = -1
            elif a == 49:
                bgc = -1
            elif a == 38 or a == 48:
                break
    else:
        i = 0
        while i < n:
            a = st[PAR + i]
            if a == 0:
                fgc, bgc, bold, rev = -1, -1, 0, 0
            elif a == 1:
                bold = 1
            elif a == 22 or a == 21:
                bold = 0
            elif a == 7:
                rev = 1
            elif a == 27:
                rev = 0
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
                c = -2
                if i + 2 < n and st[PAR + i + 1] == 5:
                    c = _xterm256(st[PAR + i + 2] & 0xFF)
                    i += 2
                elif i + 4 < n and st[PAR + i + 1] == 2:
                    c = _rgb16(st[PAR + i + 2], st[PAR + i + 3], st[PAR + i + 4])
                    i += 4
                if c != -2:
                    if a == 38:
                        fgc = c
                    else:
                        bgc = c
            i += 1
    st[PFG] = fgc
    st[PBG] = bgc
    st[BOLD] = bold
    st[REV] = rev


@njit
def _use_alt(scr, st, on, clear):
    if on:
        st[SCR] = 1
        if clear:
            _clear_screen(scr, 1)
    else:
        st[SCR] = 0


@njit
def _decmode(scr, st, n, on):
    H, W = scr.shape[2], scr.shape[3]
    for i in range(n):
        m = st[PAR + i]
        if m == 7:
            st[AUTOWRAP] = 1 if on else 0
            if not on:
                st[WP] = 0
        elif m == 6:
            st[ORIGIN] = 1 if on else 0
            _goto(st, H, W, 0, 0)
        elif m == 1049:
            if on:
                _save(st, ALTSAVED)
                _use_alt(scr, st, True, True)
            else:
                _use_alt(scr, st, False, False)
                _restore(st, ALTSAVED, H, W)
        elif m == 47 or m == 1047:
            _use_alt(scr, st, on, m == 1047 and on)
        elif m == 1048:
            if on:
                _save(st, ALTSAVED)
            else:
                _restore(st, ALTSAVED, H, W)


@njit
def _tab(st, n, W):
    st[WP] = 0
    x = st[X]
    for _ in range(n):
        nx = W - 1
        for t in range(x + 1, W):
            if st[TAB + t]:
                nx = t
                break
        x = nx
    st[X] = min(x, W - 1)


@njit
def _csi(scr, st, f):
    """A complete CSI sequence with final byte f (parameters in st)."""
    H, W = scr.shape[2], scr.shape[3]
    s = st[SCR]
    n = st[NPAR]
    if st[PBAD]:
        return
    a0 = st[PAR] if n > 0 else 0
    n1 = a0 if a0 else 1
    pbg = st[PBG] & 0xFF
    if st[NINTER]:
        if st[NINTER] == 1 and st[INTER0] == 0x21 and f == 0x70:  # CSI ! p DECSTR
            st[INSERT] = 0
            st[ORIGIN] = 0
            st[AUTOWRAP] = 1
            st[TOP] = 0
            st[BOT] = H - 1
            st[G0] = 0
            st[G1] = 0
            st[GL] = 0
            st[PFG] = -1
            st[PBG] = -1
            st[BOLD] = 0
            st[REV] = 0
        return
    if st[PRIV]:
        if f == 0x68 or f == 0x6C:
            _decmode(scr, st, n, f == 0x68)
        return
    if f == 0x4B:  # K EL
        y = st[Y]
        if a0 == 0:
            _fill(scr, s, y, st[X], W, pbg)
        elif a0 == 1:
            _fill(scr, s, y, 0, min(st[X] + 1, W), pbg)
        elif a0 == 2:
            _fill(scr, s, y, 0, W, pbg)
        st[WP] = 0
    elif f == 0x4A:  # J ED
        y, x = st[Y], st[X]
        if a0 == 0:
            _fill(scr, s, y, x, W, pbg)
            _fill_rows(scr, s, y + 1, H, pbg)
        elif a0 == 1:
            _fill_rows(scr, s, 0, y, pbg)
            _fill(scr, s, y, 0, min(x + 1, W), pbg)
        elif a0 == 2 or a0 == 3:
            _fill_rows(scr, s, 0, H, pbg)
        st[WP] = 0
    elif f == 0x41:  # A CUU
        lim = st[TOP] if st[Y] >= st[TOP] else 0
        st[Y] = max(st[Y] - n1, lim)
        st[WP] = 0
    elif f == 0x42 or f == 0x65:  # B CUD, e VPR
        lim = st[BOT] if st[Y] <= st[BOT] else H - 1
        st[Y] = min(st[Y] + n1, lim)
        st[WP] = 0
    elif f == 0x43 or f == 0x61:  # C CUF, a HPR
        st[X] = min(st[X] + n1, W - 1)
        st[WP] = 0
    elif f == 0x44:  # D CUB
        st[X] = max(st[X] - n1, 0)
        st[WP] = 0
    elif f == 0x45:  # E CNL
        st[X] = 0
        lim = st[BOT] if st[Y] <= st[BOT] else H - 1
        st[Y] = min(st[Y] + n1, lim)
        st[WP] = 0
    elif f == 0x46:  # F CPL
        st[X] = 0
        lim = st[TOP] if st[Y] >= st[TOP] else 0
        st[Y] = max(st[Y] - n1, lim)
        st[WP] = 0
    elif f == 0x47 or f == 0x60:  # G CHA, ` HPA
        st[X] = min(n1 - 1, W - 1)
        st[WP] = 0
    elif f == 0x64:  # d VPA
        _goto(st, H, W, n1 - 1, st[X])
    elif f == 0x72:  # r DECSTBM
        top = n1 - 1
        bot = (st[PAR + 1] if n > 1 and st[PAR + 1] else H) - 1
        bot = min(bot, H - 1)
        if top < bot:
            st[TOP] = top
            st[BOT] = bot
            _goto(st, H, W, 0, 0)
    elif f == 0x58:  # X ECH
        x = st[X]
        _fill(scr, s, st[Y], x, x + min(n1, W - x), pbg)
        st[WP] = 0
    elif f == 0x50:  # P DCH
        y, x = st[Y], st[X]
        k = min(n1, W - x)
        for p in range(3):
            for i in range(x, W - k):
                scr[s, p, y, i] = scr[s, p, y, i + k]
        _fill(scr, s, y, W - k, W, pbg)
        st[WP] = 0
    elif f == 0x40:  # @ ICH
        _shift_right(scr, st, st[Y], st[X], n1)
        st[WP] = 0
    elif f == 0x4C:  # L IL
        if st[TOP] <= st[Y] <= st[BOT]:
            _scroll_down(scr, s, st[Y], st[BOT], n1, pbg)
            st[X] = 0
            st[WP] = 0
    elif f == 0x4D:  # M DL
        if st[TOP] <= st[Y] <= st[BOT]:
            _scroll_up(scr, s, st[Y], st[BOT], n1, pbg)
            st[X] = 0
            st[WP] = 0
    elif f == 0x53:  # S SU
        _scroll_up(scr, s, st[TOP], st[BOT], n1, pbg)
    elif f == 0x54:  # T SD
        if n <= 1:
            _scroll_down(scr, s, st[TOP], st[BOT], n1, pbg)
    elif f == 0x62:  # b REP
        if st[X] > 0 or st[WP]:
            x = st[X] if st[WP] else st[X] - 1
            c = scr[s, 0, st[Y], x]
            for _ in range(min(n1, W * H)):
                _put(scr, st, c)
    elif f == 0x49:  # I CHT
        _tab(st, n1, W)
    elif f == 0x5A:  # Z CBT
        x = st[X]
        for _ in range(n1):
            nx = 0
            for t in range(x - 1, -1, -1):
                if st[TAB + t]:
                    nx = t
                    break
            x = nx
        st[X] = x
        st[WP] = 0
    elif f == 0x67:  # g TBC
        if a0 == 0:
            st[TAB + st[X]] = 0
        elif a0 == 3:
            for t in range(W):
                st[TAB + t] = 0
    elif f == 0x68 or f == 0x6C:  # h l SM RM
        for i in range(n):
            if st[PAR + i] == 4:
                st[INSERT] = 1 if f == 0x68 else 0
    elif f == 0x73:  # s SCOSC
        if n == 0:
            _save(st, SAVED)
    elif f == 0x75:  # u SCORC
        _restore(st, SAVED, H, W)
    # n DSR, c DA, t XTWINOPS, z (NetHack's vt_tiledata), others: no effect on the screen


@njit
def _esc(scr, st, f):
    """ESC [intermediate] final (the first intermediate, if any, in st[INTER0])."""
    H, W = scr.shape[2], scr.shape[3]
    if st[NINTER]:
        i = st[INTER0]
        if i == 0x28 or i == 0x29:  # designate G0 / G1
            st[G0 + (i - 0x28)] = 1 if f == 0x30 else 0
        elif i == 0x23 and f == 0x38:  # DECALN
            s = st[SCR]
            for y in range(H):
                for x in range(W):
                    scr[s, 0, y, x] = 0x45
                    scr[s, 1, y, x] = 7
                    scr[s, 2, y, x] = 0xFF
        return
    if f == 0x37:  # DECSC
        _save(st, SAVED)
    elif f == 0x38:  # DECRC
        _restore(st, SAVED, H, W)
    elif f == 0x44:  # IND
        _linefeed(scr, st)
    elif f == 0x45:  # NEL
        st[X] = 0
        _linefeed(scr, st)
    elif f == 0x4D:  # RI
        st[WP] = 0
        if st[Y] == st[TOP]:
            _scroll_down(scr, st[SCR], st[TOP], st[BOT], 1, st[PBG] & 0xFF)
        elif st[Y] > 0:
            st[Y] -= 1
    elif f == 0x48:  # HTS
        st[TAB + st[X]] = 1
    elif f == 0x63:  # RIS
        _reset(scr, st)


@njit(inline="always")
def _is_string_intro(b):
    return b == 0x5D or b == 0x50 or b == 0x5F or b == 0x5E or b == 0x58


@njit
def _esc_byte(scr, st, b):
    """A byte right after ESC. Returns True when the byte was consumed."""
    if b == 0x5B:
        st[PSTATE] = CSI
        st[NPAR] = 0
        st[PRIV] = 0
        st[NINTER] = 0
        st[INTER0] = 0
        st[PBAD] = 0
        st[PANY] = 0
        st[PCUR] = 0
        return True
    if _is_string_intro(b):
        st[PSTATE] = STRING
        return True
    if 0x20 <= b <= 0x2F:
        st[PSTATE] = ESC_INTER
        st[NINTER] = 1
        st[INTER0] = b
        return True
    if 0x30 <= b <= 0x7E:
        st[PSTATE] = GROUND
        st[NINTER] = 0
        _esc(scr, st, b)
        return True
    st[PSTATE] = GROUND
    return False


@njit(cache=True, nogil=True)
def feed(scr, st, data, lo, hi, tb):
    """Apply output bytes data[lo:hi] to the terminal state."""
    H, W = scr.shape[2], scr.shape[3]
    i = lo
    while i < hi:
        b = data[i]
        ps = st[PSTATE]
        if (ps == GROUND and 0x20 <= b < 0x7F and st[UNEED] == 0 and st[WP] == 0
                and st[INSERT] == 0):
            # Fast path: a run of printable ASCII on one line, state in locals, no calls.
            s, y, x = st[SCR], st[Y], st[X]
            dec = st[G0 + st[GL]]
            rev = 16 if st[REV] else 0
            pfg = st[PFG]
            code = -1
            if pfg >= 0:
                code = ((pfg | 8) if (st[BOLD] and pfg < 8) else pfg) + rev
            pbg = st[PBG] & 0xFF
            while i < hi:
                b = data[i]
                if b < 0x20 or b >= 0x7F:
                    break
                c = tb[T_DEC + b] if dec else b
                scr[s, 0, y, x] = c
                scr[s, 1, y, x] = ((0 if c == 0x20 else 7) + rev) if code < 0 else code
                scr[s, 2, y, x] = pbg
                i += 1
                if x + 1 >= W:
                    st[WP] = st[AUTOWRAP]
                    break
                x += 1
            st[X] = x
            continue
        if ps == GROUND:
            if st[UNEED] > 0:
                if st[ULO] <= b <= st[UHI]:
                    st[UCP] = (st[UCP] << 6) | (b & 0x3F)
                    st[UNEED] -= 1
                    st[ULO] = 0x80
                    st[UHI] = 0xBF
                    if st[UNEED] == 0:
                        _emit_cp(scr, st, st[UCP], tb)
                    i += 1
                    continue
                st[UNEED] = 0
                _emit_cp(scr, st, 0xFFFD, tb)
                continue  # read b again on its own
            if b >= 0x20 and b != 0x7F:
                if b < 0x80:
                    _put(scr, st, tb[T_DEC + b] if st[G0 + st[GL]] else b)
                elif not st[UTF8]:
                    _put(scr, st, tb[(T_DECCP if st[G0 + st[GL]] else T_CP) + b])
                elif 0xC2 <= b <= 0xDF:
                    st[UNEED] = 1
                    st[UCP] = b & 0x1F
                    st[ULO] = 0x80
                    st[UHI] = 0xBF
                elif 0xE0 <= b <= 0xEF:
                    st[UNEED] = 2
                    st[UCP] = b & 0x0F
                    st[ULO] = 0xA0 if b == 0xE0 else 0x80
                    st[UHI] = 0x9F if b == 0xED else 0xBF
                elif 0xF0 <= b <= 0xF4:
                    st[UNEED] = 3
                    st[UCP] = b & 0x07
                    st[ULO] = 0x90 if b == 0xF0 else 0x80
                    st[UHI] = 0x8F if b == 0xF4 else 0xBF
                else:
                    _emit_cp(scr, st, 0xFFFD, tb)
            elif b == 0x1B:
                st[PSTATE] = ESC
            elif b == 0x0A or b == 0x0B or b == 0x0C:
                _linefeed(scr, st)
            elif b == 0x0D:
                st[X] = 0
                st[WP] = 0
            elif b == 0x08:
                st[WP] = 0
                if st[X] > 0:
                    st[X] -= 1
            elif b == 0x0E:
                st[GL] = 1
            elif b == 0x0F:
                st[GL] = 0
            elif b == 0x09:
                _tab(st, 1, W)
            i += 1
        elif ps == CSI:
            if 0x30 <= b <= 0x3F and st[NINTER] == 0:
                if b <= 0x39:
                    if st[PCUR] < SAT:
                        st[PCUR] = st[PCUR] * 10 + (b - 0x30)
                    st[PANY] = 1
                elif b == 0x3B or b == 0x3A:
                    if st[NPAR] < MAXPAR:
                        st[PAR + st[NPAR]] = st[PCUR]
                        st[NPAR] += 1
                    st[PCUR] = 0
                    st[PANY] = 1
                elif st[PANY] == 0 and st[PRIV] == 0:  # < = > ? first: a private sequence
                    st[PRIV] = 1
                else:  # < = > ? anywhere else: the sequence is ignored
                    st[PBAD] = 1
                i += 1
            elif 0x20 <= b <= 0x2F:
                if st[NINTER] == 0:
                    st[INTER0] = b
                st[NINTER] += 1
                i += 1
            elif 0x40 <= b <= 0x7E:
                if st[PANY] and st[NPAR] < MAXPAR:
                    st[PAR + st[NPAR]] = st[PCUR]
                    st[NPAR] += 1
                st[PSTATE] = GROUND
                i += 1
                n = st[NPAR]
                if st[PBAD] or st[NINTER] or st[PRIV]:
                    _csi(scr, st, b)
                elif b == 0x6D:  # SGR, inline: the most common sequence
                    _sgr(st, n)
                elif b == 0x48 or b == 0x66:  # CUP, inline
                    a0 = st[PAR] if n > 0 else 0
                    row = (a0 if a0 else 1) - 1
                    col = 0
                    if n > 1:
                        col = (st[PAR + 1] if st[PAR + 1] else 1) - 1
                    if st[ORIGIN]:
                        row = min(max(row + st[TOP], st[TOP]), st[BOT])
                    st[Y] = min(max(row, 0), H - 1)
                    st[X] = min(max(col, 0), W - 1)
                    st[WP] = 0
                else:
                    _csi(scr, st, b)
            else:
                st[PSTATE] = GROUND  # abandoned; read b again
        elif ps == ESC:
            if _esc_byte(scr, st, b):
                i += 1
        elif ps == ESC_INTER:
            if 0x20 <= b <= 0x2F:
                i += 1
            elif 0x30 <= b <= 0x7E and b != 0x5B and not _is_string_intro(b):
                st[PSTATE] = GROUND
                _esc(scr, st, b)
                st[NINTER] = 0
                i += 1
            else:
                st[PSTATE] = GROUND
                st[NINTER] = 0
        elif ps == STRING:
            if b == 0x07:
                st[PSTATE] = GROUND
            elif b == 0x1B:
                st[PSTATE] = STRING_ESC
            i += 1
        else:  # STRING_ESC
            if b == 0x5C:
                st[PSTATE] = GROUND
                i += 1
            else:
                st[PSTATE] = ESC
                if _esc_byte(scr, st, b):
                    i += 1


@njit(cache=True, nogil=True)
def run(scr, st, data, starts, ends, tb, out_ch, out_fg, out_bg, out_cur, k0, want_bg, out_nat):
    """Feed records data[starts[j]:ends[j]] and snapshot a frame after each one into the
    output arrays at k0 + j (their top-left crop, blank-padded where the screen is smaller; cursor
    as in Terminal.cursor). ``out_nat`` [B, H, W]
    (empty: not wanted) also gets the characters of the whole screen."""
    R = out_ch.shape[1]
    C = out_ch.shape[2]
    H, W = scr.shape[2], scr.shape[3]
    RY, CX = min(R, H), min(C, W)  # what of the frame this screen fills
    want_nat = out_nat.shape[0] > 0
    for j in range(starts.shape[0]):
        feed(scr, st, data, starts[j], ends[j], tb)
        s = st[SCR]
        k = k0 + j
        if want_nat:
            for y in range(H):
                for x in range(W):
                    out_nat[k, y, x] = scr[s, 0, y, x]
        for y in range(RY):
            for x in range(CX):
                out_ch[k, y, x] = scr[s, 0, y, x]
                out_fg[k, y, x] = scr[s, 1, y, x]
        if want_bg:
            for y in range(RY):
                for x in range(CX):
                    out_bg[k, y, x] = scr[s, 2, y, x]
        if RY < R or CX < C:  # a frame larger than this screen: blank padding, default colours
            for y in range(R):
                for x in range(CX if y < RY else 0, C):
                    out_ch[k, y, x] = 32
                    out_fg[k, y, x] = 0
                    if want_bg:
                        out_bg[k, y, x] = 255  # -1: the terminal's default background
        x = st[X] + (1 if st[WP] else 0)
        out_cur[k, 0] = min(st[Y], R)
        out_cur[k, 1] = min(x, C)


# ---- container headers ---------------------------------------------------------------------------

@njit(inline="always")
def _i32(buf, p):
    v = np.int64(buf[p]) | (np.int64(buf[p + 1]) << 8) | (np.int64(buf[p + 2]) << 16) \
        | (np.int64(buf[p + 3]) << 24)
    return v - (1 << 32) if v >= (1 << 31) else v


@njit(cache=True, nogil=True)
def parse_records(buf, pos, nle, max_record, cap, sec, usec, ch, start, end):
    """The compiled twin of container._parse_py (same outputs, same problem codes)."""
    hs = 13 if nle else 12
    size = buf.shape[0]
    n = 0
    while n < cap and size - pos >= hs:
        s = _i32(buf, pos)
        u = _i32(buf, pos + 4)
        ln = _i32(buf, pos + 8)
        c = buf[pos + 12] if nle else 0
        if ln < 0:
            return n, pos, 1
        if ln > max_record:
            return n, pos, 2
        if u < 0 or u >= 1000000:
            return n, pos, 3
        if c > 2:
            return n, pos, 4
        if (c == 1 and ln != 1) or (c == 2 and ln != 4):
            return n, pos, 5
        e = pos + hs + ln
        if e > size:
            break
        sec[n] = s
        usec[n] = u
        ch[n] = c
        start[n] = pos + hs
        end[n] = e
        pos = e
        n += 1
    return n, pos, 0
