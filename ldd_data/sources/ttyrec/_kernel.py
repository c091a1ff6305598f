"""The compiled engine: the emulator of ``terminal.Terminal`` as a byte-level state machine in Numba.

Why: the pure-Python emulator spends its time per escape sequence (a NetHack frame has 30 or
more), which keeps it below NLE's C converter. The same semantics compiled by Numba run a whole
batch of records per call, so Python only pays per batch. ``terminal.Terminal`` stays the
reference: the tests require both engines to produce identical frames.

Parser states follow the classic DEC/xterm model, with the conventions of the reference
tokenizer: a byte that cannot continue a sequence abandons it and is then read on its own; string
sequences (OSC, DCS, APC, PM, SOS) are skipped up to BEL, ST or the next ESC; malformed UTF-8
becomes one U+FFFD per maximal invalid subpart (Python's ``errors="replace"``).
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
NST = 56
MAXPAR = 32

GROUND, ESC, ESC_INTER, CSI, STRING, STRING_ESC = 0, 1, 2, 3, 4, 5
SAT = 1 << 30  # numeric parameters saturate here (the reference clamps them anyway)
SUB = charmaps.SUBSTITUTE


def _tables():
    uni = np.full(65536, charmaps.SUBSTITUTE, np.uint8)
    uni[:256] = np.arange(256, dtype=np.uint8)
    for cp, b in charmaps.UNICODE_TO_ASCII.items():
        if cp < 65536:
            uni[cp] = b
    deffg = np.array([0 if b == 0x20 else 7 for b in range(256)], np.uint8)
    return (np.frombuffer(charmaps.DEC_TABLE, np.uint8).copy(),
            np.frombuffer(charmaps.CP437_TABLE, np.uint8).copy(),
            np.frombuffer(charmaps.DEC_CP437_TABLE, np.uint8).copy(), uni, deffg)


DEC_T, CP_T, DECCP_T, UNI_T, DEFFG_T = _tables()


def new_state(cols: int, rows: int, utf8: bool, nle_sgr: bool):
    ch = np.full((2, rows, cols), 0x20, np.uint8)
    fg = np.zeros((2, rows, cols), np.uint8)
    bg = np.full((2, rows, cols), 0xFF, np.uint8)
    tabs = np.zeros(cols, np.uint8)
    tabs[8::8] = 1
    st = np.zeros(NST, np.int64)
    st[BOT] = rows - 1
    st[AUTOWRAP] = 1
    st[PFG] = st[PBG] = -1
    st[UTF8] = 1 if utf8 else 0
    st[NLESGR] = 1 if nle_sgr else 0
    par = np.zeros(MAXPAR, np.int64)
    return ch, fg, bg, tabs, st, par


# ---- primitives ----------------------------------------------------------------------------------

@njit(cache=True, inline="always")
def _fill(ch, fg, bg, s, y, x0, x1, pbg):
    for x in range(x0, x1):
        ch[s, y, x] = 0x20
        fg[s, y, x] = 0
        bg[s, y, x] = pbg


@njit(cache=True)
def _fill_rows(ch, fg, bg, s, y0, y1, pbg):
    W = ch.shape[2]
    for y in range(y0, y1):
        _fill(ch, fg, bg, s, y, 0, W, pbg)


@njit(cache=True)
def _scroll_up(ch, fg, bg, s, top, bot, n, pbg):
    n = min(n, bot - top + 1)
    if n <= 0:
        return
    for y in range(top, bot + 1 - n):
        ch[s, y, :] = ch[s, y + n, :]
        fg[s, y, :] = fg[s, y + n, :]
        bg[s, y, :] = bg[s, y + n, :]
    _fill_rows(ch, fg, bg, s, bot + 1 - n, bot + 1, pbg)


@njit(cache=True)
def _scroll_down(ch, fg, bg, s, top, bot, n, pbg):
    n = min(n, bot - top + 1)
    if n <= 0:
        return
    for y in range(bot, top + n - 1, -1):
        ch[s, y, :] = ch[s, y - n, :]
        fg[s, y, :] = fg[s, y - n, :]
        bg[s, y, :] = bg[s, y - n, :]
    _fill_rows(ch, fg, bg, s, top, top + n, pbg)


@njit(cache=True)
def _linefeed(ch, fg, bg, st):
    st[WP] = 0
    H = ch.shape[1]
    if st[Y] == st[BOT]:
        _scroll_up(ch, fg, bg, st[SCR], st[TOP], st[BOT], 1, st[PBG] & 0xFF)
    elif st[Y] < H - 1:
        st[Y] += 1


@njit(cache=True)
def _shift_right(ch, fg, bg, st, y, x, n):
    W = ch.shape[2]
    s = st[SCR]
    n = min(n, W - x)
    for i in range(W - 1, x + n - 1, -1):
        ch[s, y, i] = ch[s, y, i - n]
        fg[s, y, i] = fg[s, y, i - n]
        bg[s, y, i] = bg[s, y, i - n]
    _fill(ch, fg, bg, s, y, x, x + n, st[PBG] & 0xFF)


@njit(cache=True)
def _goto(st, H, W, row, col):
    if st[ORIGIN]:
        row = min(max(row + st[TOP], st[TOP]), st[BOT])
    st[Y] = min(max(row, 0), H - 1)
    st[X] = min(max(col, 0), W - 1)
    st[WP] = 0


@njit(cache=True, inline="always")
def _put(ch, fg, bg, st, c):
    """Print one stored byte at the cursor."""
    W = ch.shape[2]
    if st[WP]:
        st[WP] = 0
        if st[AUTOWRAP]:
            st[X] = 0
            _linefeed(ch, fg, bg, st)
    x, y, s = st[X], st[Y], st[SCR]
    if st[INSERT]:
        _shift_right(ch, fg, bg, st, y, x, 1)
    ch[s, y, x] = c
    if st[PFG] < 0:
        col = (0 if c == 0x20 else 7) + (16 if st[REV] else 0)
    else:
        f = st[PFG]
        if st[BOLD] and f < 8:
            f = f | 8
        col = f + (16 if st[REV] else 0)
    fg[s, y, x] = col
    bg[s, y, x] = st[PBG] & 0xFF
    if x + 1 >= W:
        st[X] = W - 1
        st[WP] = st[AUTOWRAP]
    else:
        st[X] = x + 1


@njit(cache=True)
def _emit_cp(ch, fg, bg, st, cp, uni_t, dec_t):
    dec = st[G0 + st[GL]]
    if cp < 128 and dec:
        b = dec_t[cp]
    elif cp < 65536:
        b = uni_t[cp]
    else:
        b = SUB
    _put(ch, fg, bg, st, b)


@njit(cache=True)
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


@njit(cache=True)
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


@njit(cache=True)
def _clear_screen(ch, fg, bg, s):
    ch[s, :, :] = 0x20
    fg[s, :, :] = 0
    bg[s, :, :] = 0xFF


@njit(cache=True)
def _reset(ch, fg, bg, tabs, st):
    H, W = ch.shape[1], ch.shape[2]
    st[SCR] = 0
    _clear_screen(ch, fg, bg, 0)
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
    tabs[:] = 0
    for i in range(8, W, 8):
        tabs[i] = 1
    st[SAVED] = 0
    st[ALTSAVED] = 0
    st[PFG] = -1
    st[PBG] = -1
    st[BOLD] = 0
    st[REV] = 0


@njit(cache=True)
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


@njit(cache=True)
def _rgb16(r, g, b):
    hi = max(r, max(g, b))
    if hi < 64:
        return 0
    h = hi // 2
    base = (1 if r > h else 0) | (2 if g > h else 0) | (4 if b > h else 0)
    return base + (8 if hi > 191 else 0)


@njit(cache=True)
def _sgr(st, par, n):
    fgc, bgc, bold, rev = st[PFG], st[PBG], st[BOLD], st[REV]
    if n == 0:
        par[0] = 0
        n = 1
    if st[NLESGR]:
        for i in range(n):
            a = par[i]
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
            a = par[i]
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
                if i + 2 < n and par[i + 1] == 5:
                    c = _xterm256(par[i + 2] & 0xFF)
                    i += 2
                elif i + 4 < n and par[i + 1] == 2:
                    c = _rgb16(par[i + 2], par[i + 3], par[i + 4])
                    i += 4
                if c != -2:
                    if a == 38:
                        fgc = c
                    else:
                        bgc = c
            i += 1
    st[PFG], st[PBG], st[BOLD], st[REV] = fgc, bgc, bold, rev


@njit(cache=True)
def _use_alt(ch, fg, bg, st, on, clear):
    if on:
        st[SCR] = 1
        if clear:
            _clear_screen(ch, fg, bg, 1)
    else:
        st[SCR] = 0


@njit(cache=True)
def _decmode(ch, fg, bg, st, par, n, on):
    H, W = ch.shape[1], ch.shape[2]
    for i in range(n):
        m = par[i]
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
                _use_alt(ch, fg, bg, st, True, True)
            else:
                _use_alt(ch, fg, bg, st, False, False)
                _restore(st, ALTSAVED, H, W)
        elif m == 47 or m == 1047:
            _use_alt(ch, fg, bg, st, on, m == 1047 and on)
        elif m == 1048:
            if on:
                _save(st, ALTSAVED)
            else:
                _restore(st, ALTSAVED, H, W)


@njit(cache=True)
def _tab(st, tabs, n, W):
    st[WP] = 0
    x = st[X]
    for _ in range(n):
        nx = W - 1
        for t in range(x + 1, W):
            if tabs[t]:
                nx = t
                break
        x = nx
    st[X] = min(x, W - 1)


@njit(cache=True)
def _csi(ch, fg, bg, tabs, st, par, final):
    H, W = ch.shape[1], ch.shape[2]
    s = st[SCR]
    n = st[NPAR]
    if st[PBAD]:
        return
    f = final
    a0 = par[0] if n > 0 else 0
    n1 = a0 if a0 else 1
    pbg = st[PBG] & 0xFF
    if st[NINTER]:
        if st[NINTER] == 1 and st[INTER0] == 0x21 and f == 0x70:  # DECSTR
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
            _decmode(ch, fg, bg, st, par, n, f == 0x68)
        return
    if f == 0x6D:  # m
        _sgr(st, par, n)
    elif f == 0x48 or f == 0x66:  # H f
        row = (a0 if a0 else 1) - 1
        col = 0
        if n > 1:
            col = (par[1] if par[1] else 1) - 1
        _goto(st, H, W, row, col)
    elif f == 0x4B:  # K
        y = st[Y]
        if a0 == 0:
            _fill(ch, fg, bg, s, y, st[X], W, pbg)
        elif a0 == 1:
            _fill(ch, fg, bg, s, y, 0, min(st[X] + 1, W), pbg)
        elif a0 == 2:
            _fill(ch, fg, bg, s, y, 0, W, pbg)
        st[WP] = 0
    elif f == 0x4A:  # J
        y, x = st[Y], st[X]
        if a0 == 0:
            _fill(ch, fg, bg, s, y, x, W, pbg)
            _fill_rows(ch, fg, bg, s, y + 1, H, pbg)
        elif a0 == 1:
            _fill_rows(ch, fg, bg, s, 0, y, pbg)
            _fill(ch, fg, bg, s, y, 0, min(x + 1, W), pbg)
        elif a0 == 2 or a0 == 3:
            _fill_rows(ch, fg, bg, s, 0, H, pbg)
        st[WP] = 0
    elif f == 0x41:  # A
        lim = st[TOP] if st[Y] >= st[TOP] else 0
        st[Y] = max(st[Y] - n1, lim)
        st[WP] = 0
    elif f == 0x42 or f == 0x65:  # B e
        lim = st[BOT] if st[Y] <= st[BOT] else H - 1
        st[Y] = min(st[Y] + n1, lim)
        st[WP] = 0
    elif f == 0x43 or f == 0x61:  # C a
        st[X] = min(st[X] + n1, W - 1)
        st[WP] = 0
    elif f == 0x44:  # D
        st[X] = max(st[X] - n1, 0)
        st[WP] = 0
    elif f == 0x45 or f == 0x46:  # E F
        st[X] = 0
        if f == 0x45:
            lim = st[BOT] if st[Y] <= st[BOT] else H - 1
            st[Y] = min(st[Y] + n1, lim)
        else:
            lim = st[TOP] if st[Y] >= st[TOP] else 0
            st[Y] = max(st[Y] - n1, lim)
        st[WP] = 0
    elif f == 0x47 or f == 0x60:  # G `
        st[X] = min(n1 - 1, W - 1)
        st[WP] = 0
    elif f == 0x64:  # d
        _goto(st, H, W, n1 - 1, st[X])
    elif f == 0x72:  # r
        top = n1 - 1
        bot = (par[1] if n > 1 and par[1] else H) - 1
        bot = min(bot, H - 1)
        if top < bot:
            st[TOP] = top
            st[BOT] = bot
            _goto(st, H, W, 0, 0)
    elif f == 0x58:  # X
        x = st[X]
        _fill(ch, fg, bg, s, st[Y], x, x + min(n1, W - x), pbg)
        st[WP] = 0
    elif f == 0x50:  # P
        y, x = st[Y], st[X]
        k = min(n1, W - x)
        for i in range(x, W - k):
            ch[s, y, i] = ch[s, y, i + k]
            fg[s, y, i] = fg[s, y, i + k]
            bg[s, y, i] = bg[s, y, i + k]
        _fill(ch, fg, bg, s, y, W - k, W, pbg)
        st[WP] = 0
    elif f == 0x40:  # @
        _shift_right(ch, fg, bg, st, st[Y], st[X], n1)
        st[WP] = 0
    elif f == 0x4C:  # L
        if st[TOP] <= st[Y] <= st[BOT]:
            _scroll_down(ch, fg, bg, s, st[Y], st[BOT], n1, pbg)
            st[X] = 0
            st[WP] = 0
    elif f == 0x4D:  # M
        if st[TOP] <= st[Y] <= st[BOT]:
            _scroll_up(ch, fg, bg, s, st[Y], st[BOT], n1, pbg)
            st[X] = 0
            st[WP] = 0
    elif f == 0x53:  # S
        _scroll_up(ch, fg, bg, s, st[TOP], st[BOT], n1, pbg)
    elif f == 0x54:  # T
        if n <= 1:
            _scroll_down(ch, fg, bg, s, st[TOP], st[BOT], n1, pbg)
    elif f == 0x62:  # b REP
        if st[X] > 0 or st[WP]:
            x = st[X] if st[WP] else st[X] - 1
            c = ch[s, st[Y], x]
            for _ in range(min(n1, W * H)):
                _put(ch, fg, bg, st, c)
    elif f == 0x49:  # I
        _tab(st, tabs, n1, W)
    elif f == 0x5A:  # Z
        x = st[X]
        for _ in range(n1):
            nx = 0
            for t in range(x - 1, -1, -1):
                if tabs[t]:
                    nx = t
                    break
            x = nx
        st[X] = x
        st[WP] = 0
    elif f == 0x67:  # g
        if a0 == 0:
            tabs[st[X]] = 0
        elif a0 == 3:
            tabs[:] = 0
    elif f == 0x68 or f == 0x6C:  # h l
        for i in range(n):
            if par[i] == 4:
                st[INSERT] = 1 if f == 0x68 else 0
    elif f == 0x73:  # s
        if n == 0:
            _save(st, SAVED)
    elif f == 0x75:  # u
        _restore(st, SAVED, H, W)


@njit(cache=True)
def _esc(ch, fg, bg, tabs, st, final):
    H, W = ch.shape[1], ch.shape[2]
    f = final
    if st[NINTER]:
        i = st[INTER0]
        if i == 0x28 or i == 0x29:
            st[G0 + (i - 0x28)] = 1 if f == 0x30 else 0
        elif i == 0x23 and f == 0x38:
            s = st[SCR]
            ch[s, :, :] = 0x45
            fg[s, :, :] = 7
            bg[s, :, :] = 0xFF
        return
    if f == 0x37:
        _save(st, SAVED)
    elif f == 0x38:
        _restore(st, SAVED, H, W)
    elif f == 0x44:
        _linefeed(ch, fg, bg, st)
    elif f == 0x45:
        st[X] = 0
        _linefeed(ch, fg, bg, st)
    elif f == 0x4D:
        st[WP] = 0
        if st[Y] == st[TOP]:
            _scroll_down(ch, fg, bg, st[SCR], st[TOP], st[BOT], 1, st[PBG] & 0xFF)
        elif st[Y] > 0:
            st[Y] -= 1
    elif f == 0x48:
        tabs[st[X]] = 1
    elif f == 0x63:
        _reset(ch, fg, bg, tabs, st)


@njit(cache=True, inline="always")
def _is_string_intro(b):
    return b == 0x5D or b == 0x50 or b == 0x5F or b == 0x5E or b == 0x58


@njit(cache=True)
def _esc_byte(ch, fg, bg, tabs, st, par, b):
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
        _esc(ch, fg, bg, tabs, st, b)
        return True
    st[PSTATE] = GROUND
    return False


@njit(cache=True)
def _utf8_bad(ch, fg, bg, st, uni_t, dec_t):
    st[UNEED] = 0
    _emit_cp(ch, fg, bg, st, 0xFFFD, uni_t, dec_t)


@njit(cache=True)
def feed(ch, fg, bg, tabs, st, par, data, lo, hi, dec_t, cp_t, deccp_t, uni_t):
    """Apply output bytes data[lo:hi] to the terminal state."""
    i = lo
    while i < hi:
        b = data[i]
        ps = st[PSTATE]
        if ps == GROUND:
            if st[UNEED] > 0:
                if st[ULO] <= b <= st[UHI]:
                    st[UCP] = (st[UCP] << 6) | (b & 0x3F)
                    st[UNEED] -= 1
                    st[ULO] = 0x80
                    st[UHI] = 0xBF
                    if st[UNEED] == 0:
                        _emit_cp(ch, fg, bg, st, st[UCP], uni_t, dec_t)
                    i += 1
                    continue
                _utf8_bad(ch, fg, bg, st, uni_t, dec_t)
                continue  # read b again on its own
            if b >= 0x20 and b != 0x7F:
                if b < 0x80:
                    if st[G0 + st[GL]]:
                        _put(ch, fg, bg, st, dec_t[b])
                    else:
                        _put(ch, fg, bg, st, b)
                elif not st[UTF8]:
                    if st[G0 + st[GL]]:
                        _put(ch, fg, bg, st, deccp_t[b])
                    else:
                        _put(ch, fg, bg, st, cp_t[b])
                else:
                    if 0xC2 <= b <= 0xDF:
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
                        _emit_cp(ch, fg, bg, st, 0xFFFD, uni_t, dec_t)
            elif b == 0x1B:
                st[PSTATE] = ESC
            elif b == 0x0A or b == 0x0B or b == 0x0C:
                _linefeed(ch, fg, bg, st)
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
                _tab(st, tabs, 1, ch.shape[2])
            i += 1
        elif ps == ESC:
            if _esc_byte(ch, fg, bg, tabs, st, par, b):
                i += 1
        elif ps == CSI:
            if 0x30 <= b <= 0x3F and st[NINTER] == 0:
                if b <= 0x39:
                    if st[PCUR] < SAT:
                        st[PCUR] = st[PCUR] * 10 + (b - 0x30)
                    st[PANY] = 1
                elif b == 0x3B or b == 0x3A:
                    if st[NPAR] < MAXPAR:
                        par[st[NPAR]] = st[PCUR]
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
                    par[st[NPAR]] = st[PCUR]
                    st[NPAR] += 1
                st[PSTATE] = GROUND
                _csi(ch, fg, bg, tabs, st, par, b)
                i += 1
            else:
                st[PSTATE] = GROUND  # abandoned; read b again
        elif ps == ESC_INTER:
            if 0x20 <= b <= 0x2F:
                i += 1
            elif 0x30 <= b <= 0x7E and b != 0x5B and not _is_string_intro(b):
                st[PSTATE] = GROUND
                _esc(ch, fg, bg, tabs, st, b)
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
                if _esc_byte(ch, fg, bg, tabs, st, par, b):
                    i += 1


@njit(cache=True)
def run(ch, fg, bg, tabs, st, par, data, offsets, dec_t, cp_t, deccp_t, uni_t,
        out_ch, out_fg, out_bg, out_cur, k0, want_bg):
    """Feed records data[offsets[j]:offsets[j+1]] and snapshot a frame after each one into the
    output arrays at k0 + j (24x80 crop; cursor as in Terminal.cursor)."""
    R = out_ch.shape[1]
    C = out_ch.shape[2]
    for j in range(offsets.shape[0] - 1):
        feed(ch, fg, bg, tabs, st, par, data, offsets[j], offsets[j + 1], dec_t, cp_t, deccp_t, uni_t)
        s = st[SCR]
        k = k0 + j
        out_ch[k, :, :] = ch[s, :R, :C]
        out_fg[k, :, :] = fg[s, :R, :C]
        if want_bg:
            out_bg[k, :, :] = bg[s, :R, :C]
        x = st[X] + (1 if st[WP] else 0)
        out_cur[k, 0] = min(st[Y], R)
        out_cur[k, 1] = min(x, C)
