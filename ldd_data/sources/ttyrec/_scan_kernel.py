"""The compiled geometry scan: the streaming twin of ``geometry``'s regex scanner, in Numba.

The largest row and column that positioning addresses, the column where text written from a
known column ends, and whether the bytes are valid UTF-8, in one pass over the records with its
state in one int64 array (``SC_*`` indices). Tests require the same geometry as the reference.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from ._kernel import SAT

(SC_MAXR, SC_MAXC, SC_EXTENT, SC_MODE, SC_AFTERCR, SC_RUNKIND, SC_RUNCOL, SC_RUNBYTES,
 SC_RUNWIDTH, SC_EPSTAGE, SC_EPLEN, SC_EPSEMI, SC_P0, SC_P0ANY, SC_P1, SC_P1ANY, SC_UNEED,
 SC_ULO, SC_UHI, SC_UBAD, SC_N) = range(21)
_SEARCH, _RUN, _ESCP = 0, 1, 2


def new_scan(extent: bool) -> np.ndarray:
    sc = np.zeros(SC_N, np.int64)
    sc[SC_EXTENT] = 1 if extent else 0
    return sc


@njit
def _end_run(sc):
    if sc[SC_RUNKIND] == 1:
        col = sc[SC_RUNCOL]
        if sc[SC_EXTENT] and sc[SC_RUNBYTES] > 0 and col + sc[SC_RUNBYTES] - 1 > sc[SC_MAXC]:
            col = col + sc[SC_RUNWIDTH] - 1
        sc[SC_MAXC] = max(sc[SC_MAXC], col)
    sc[SC_RUNKIND] = 0
    sc[SC_RUNBYTES] = 0
    sc[SC_RUNWIDTH] = 0
    sc[SC_AFTERCR] = 0


@njit
def _start_run(sc, kind, col):
    sc[SC_MODE] = _RUN
    sc[SC_RUNKIND] = kind
    sc[SC_RUNCOL] = col
    sc[SC_RUNBYTES] = 0
    sc[SC_RUNWIDTH] = 0


@njit(cache=True, nogil=True)
def scan_records(data, starts, ends, sc):
    for j in range(starts.shape[0]):
        _scan(data, starts[j], ends[j], sc)


@njit
def _scan(data, lo, hi, sc):
    for i in range(lo, hi):
        b = data[i]
        # UTF-8 validity, independent of everything else
        fresh = True
        if sc[SC_UNEED] > 0:
            if sc[SC_ULO] <= b <= sc[SC_UHI]:
                sc[SC_UNEED] -= 1
                sc[SC_ULO] = 0x80
                sc[SC_UHI] = 0xBF
                fresh = False
            else:
                sc[SC_UBAD] = 1
                sc[SC_UNEED] = 0
        if fresh and b >= 0x80:
            if 0xC2 <= b <= 0xDF:
                sc[SC_UNEED] = 1
                sc[SC_ULO] = 0x80
                sc[SC_UHI] = 0xBF
            elif 0xE0 <= b <= 0xEF:
                sc[SC_UNEED] = 2
                sc[SC_ULO] = 0xA0 if b == 0xE0 else 0x80
                sc[SC_UHI] = 0x9F if b == 0xED else 0xBF
            elif 0xF0 <= b <= 0xF4:
                sc[SC_UNEED] = 3
                sc[SC_ULO] = 0x90 if b == 0xF0 else 0x80
                sc[SC_UHI] = 0x8F if b == 0xF4 else 0xBF
            else:
                sc[SC_UBAD] = 1
        # geometry tokens
        again = True
        while again:
            again = False
            mode = sc[SC_MODE]
            if mode == _ESCP:
                if sc[SC_EPSTAGE] == 0:
                    if b == 0x5B:
                        sc[SC_EPSTAGE] = 1
                        sc[SC_EPLEN] = 2
                        continue
                    _abort_esc(sc)
                    again = True
                    continue
                if 0x30 <= b <= 0x39:
                    v = b - 0x30
                    if sc[SC_EPSEMI] == 0:
                        if sc[SC_P0] < SAT:
                            sc[SC_P0] = sc[SC_P0] * 10 + v
                        sc[SC_P0ANY] = 1
                    elif sc[SC_EPSEMI] == 1:
                        if sc[SC_P1] < SAT:
                            sc[SC_P1] = sc[SC_P1] * 10 + v
                        sc[SC_P1ANY] = 1
                    sc[SC_EPLEN] += 1
                elif b == 0x3B:
                    sc[SC_EPSEMI] += 1
                    sc[SC_EPLEN] += 1
                else:
                    _esc_final(sc, b)
                    if not (b == 0x6D or b == 0x4B or b == 0x43 or b == 0x48 or b == 0x66
                            or b == 0x64 or b == 0x72 or b == 0x60 or b == 0x47):
                        again = True  # not a final we know: read b again on its own
                continue
            if b == 0x1B:
                if mode == _RUN:
                    sc[SC_MODE] = _ESCP
                    sc[SC_EPSTAGE] = 0
                    sc[SC_EPSEMI] = 0
                    sc[SC_P0] = sc[SC_P0ANY] = sc[SC_P1] = sc[SC_P1ANY] = 0
                    sc[SC_EPLEN] = 1
                    sc[SC_RUNKIND] = sc[SC_RUNKIND] + 10  # remember the run while parsing
                else:
                    sc[SC_MODE] = _ESCP
                    sc[SC_EPSTAGE] = 0
                    sc[SC_EPSEMI] = 0
                    sc[SC_P0] = sc[SC_P0ANY] = sc[SC_P1] = sc[SC_P1ANY] = 0
                    sc[SC_EPLEN] = 1
                sc[SC_AFTERCR] = 0
                continue
            if b == 0x0D:
                _end_run(sc)
                _start_run(sc, 1, 1)
                sc[SC_AFTERCR] = 1
                continue
            if mode == _RUN:
                if sc[SC_AFTERCR] and b == 0x0A:
                    sc[SC_AFTERCR] = 0
                    continue
                sc[SC_AFTERCR] = 0
                if 0x20 <= b <= 0x7E:
                    sc[SC_RUNBYTES] += 1
                    sc[SC_RUNWIDTH] += 1
                else:
                    _end_run(sc)
                    sc[SC_MODE] = _SEARCH


@njit
def _abort_esc(sc):
    """The ESC was not the start of anything we scan for: a run it interrupted ends."""
    if sc[SC_RUNKIND] >= 10:
        sc[SC_RUNKIND] -= 10
        _end_run(sc)
    sc[SC_MODE] = _SEARCH


@njit
def _esc_final(sc, f):
    in_run = sc[SC_RUNKIND] >= 10
    if in_run and (f == 0x6D or f == 0x4B or f == 0x43):
        # colour / erase / cursor forward inside a run: the run goes on
        sc[SC_RUNKIND] -= 10
        sc[SC_RUNBYTES] += sc[SC_EPLEN] + 1
        if f == 0x43:
            sc[SC_RUNWIDTH] += sc[SC_P0] if sc[SC_P0ANY] else 1
        sc[SC_MODE] = _RUN
        return
    if in_run:
        sc[SC_RUNKIND] -= 10
        _end_run(sc)
    sc[SC_MODE] = _SEARCH
    if sc[SC_EPSEMI] > 1:
        return
    if f == 0x48 or f == 0x66:
        sc[SC_MAXR] = max(sc[SC_MAXR], sc[SC_P0] if sc[SC_P0ANY] else 1)
        col = sc[SC_P1] if (sc[SC_EPSEMI] == 1 and sc[SC_P1ANY]) else 1
        _start_run(sc, 1, col)
    elif f == 0x64:
        sc[SC_MAXR] = max(sc[SC_MAXR], sc[SC_P0] if sc[SC_P0ANY] else 1)
        _start_run(sc, 2, 0)
    elif f == 0x72:
        if sc[SC_EPSEMI] == 1 and sc[SC_P1ANY]:
            sc[SC_MAXR] = max(sc[SC_MAXR], sc[SC_P1])
        _start_run(sc, 2, 0)
    elif f == 0x47 or f == 0x60:
        _start_run(sc, 1, sc[SC_P0] if sc[SC_P0ANY] else 1)


@njit(cache=True, nogil=True)
def scan_finish(sc):
    if sc[SC_RUNKIND] >= 10:
        sc[SC_RUNKIND] -= 10
    _end_run(sc)
    sc[SC_MODE] = _SEARCH
