"""Compiled passes over batches of screens [T, 24, 80]: distinct rows, window markers, text cuts.

Most frames of a recording repeat the rows of the frame before, so these kernels compare rows as
64-bit words and do the real work only where something changed; ``screen.language_fields`` then
decodes each distinct message row and status block once. Each kernel also runs as plain Python
(``ldd_data.jit``), and tests require the two to agree.
"""
from __future__ import annotations

import itertools

import numpy as np

from ...jit import njit

# Python's str.isspace over latin-1: what rstrip() removes from a decoded row.
SPACE = np.array([chr(i).isspace() for i in range(256)], np.bool_)


@njit
def _row_marker(chars: np.ndarray, t: int, r: int) -> bool:
    """Whether row ``r`` of screen ``t`` holds '(end)', '--More--' or ' of '. Keyed on the byte of
    each marker that maps rarely show (')', 'M', 'f'), not on '-' or '(' (walls and items). Indexed
    in place: a view of the row per call costs more than the search (reference counting)."""
    w = chars.shape[2]
    for c in range(1, w):
        ch = chars[t, r, c]
        if ch == 41:  # (end)
            if (c >= 4 and chars[t, r, c - 4] == 40 and chars[t, r, c - 3] == 101
                    and chars[t, r, c - 2] == 110 and chars[t, r, c - 1] == 100):
                return True
        elif ch == 77:  # --More--
            if (c >= 2 and c + 5 < w and chars[t, r, c - 2] == 45 and chars[t, r, c - 1] == 45
                    and chars[t, r, c + 1] == 111 and chars[t, r, c + 2] == 114 and chars[t, r, c + 3] == 101
                    and chars[t, r, c + 4] == 45 and chars[t, r, c + 5] == 45):
                return True
        elif ch == 102:  # noqa: SIM102 - ' of ' as in (2 of 3); one branch per marker, as above
            if c >= 2 and c + 1 < w and chars[t, r, c - 2] == 32 and chars[t, r, c - 1] == 111 \
                    and chars[t, r, c + 1] == 32:
                return True
    return False


def row_words(block: np.ndarray) -> np.ndarray:
    """Blocks [T, R, W] of bytes as [T, R, ceil(W / 8)] uint64 words (zero padded), for compares."""
    block = np.ascontiguousarray(block, np.uint8)
    w = block.shape[-1]
    if w % 8:
        pad = np.zeros(block.shape[:-1] + (8 - w % 8,), np.uint8)
        block = np.concatenate([block, pad], axis=-1)
    return block.view(np.uint64)


@njit
def _same_row(words: np.ndarray, t: int, r: int, u: int) -> bool:
    """Whether row ``r`` of frame ``t`` equals row ``r`` of frame ``u`` (rows as uint64 words)."""
    for c in range(words.shape[2]):
        if words[t, r, c] != words[u, r, c]:
            return False
    return True


@njit
def _window_kernel(chars: np.ndarray, words: np.ndarray) -> np.ndarray:
    n, h, _ = chars.shape
    out = np.zeros(n, np.bool_)
    rows = np.zeros(h, np.bool_)
    for t in range(n):
        found = False
        for r in range(1, h):
            if t > 0 and _same_row(words, t, r, t - 1):
                found |= rows[r]
                continue
            rows[r] = _row_marker(chars, t, r)
            found |= rows[r]
        out[t] = found
    return out


def window_candidates(chars: np.ndarray, words: np.ndarray | None = None) -> np.ndarray:
    """Frames [T, 24, 80] whose rows 1.. hold '(end)', '--More--' or ' of ' (a window's last line).

    A row's answer depends on the row alone, and most rows repeat from the frame before, so only
    the rows that changed are searched."""
    chars = np.ascontiguousarray(chars, np.uint8)
    return _window_kernel(chars, row_words(chars) if words is None else words)


@njit
def _distinct_kernel(words: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n, _, k = words.shape  # [T, 1, K]: one row per frame
    inverse = np.empty(n, np.int64)
    first = np.empty(n, np.int64)
    size = 16
    while size < 2 * n:
        size *= 2
    table = np.full(size, -1, np.int64)  # open addressing: slot -> distinct id
    m = 0
    for t in range(n):
        if t > 0 and _same_row(words, t, 0, t - 1):
            inverse[t] = inverse[t - 1]
            continue
        h = np.uint64(1469598103934665603)
        for c in range(k):
            h = (h ^ words[t, 0, c]) * np.uint64(1099511628211)
        h ^= h >> np.uint64(29)
        slot = np.int64(h & np.uint64(size - 1))
        while True:
            d = table[slot]
            if d < 0:
                table[slot] = m
                first[m] = t
                inverse[t] = m
                m += 1
                break
            if _same_row(words, t, 0, first[d]):
                inverse[t] = d
                break
            slot = (slot + 1) & (size - 1)
    return first[:m].copy(), inverse


def distinct(block: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(first frame showing each distinct block, in order of appearance; inverse) for blocks
    [T, ...] of bytes. Compiled: a frame equal to the one before costs one compare, the others a
    hash lookup (with a full compare, so it is exact)."""
    n = len(block)
    flat = np.ascontiguousarray(block, np.uint8).reshape(n, 1, -1)
    with np.errstate(over="ignore"):  # the hash wraps (what uncompiled numpy warns about)
        return _distinct_kernel(row_words(flat).reshape(n, 1, -1))


@njit
def _rstrip_end(row: np.ndarray, end: int, space: np.ndarray) -> int:
    while end > 0 and space[row[end - 1]]:
        end -= 1
    return end


@njit
def message_texts(rows: np.ndarray, space: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The message of each row 0 [M, 80] with no window over it (screen._message), as latin-1
    bytes (buffer, offsets): blanks around it and a trailing --More-- removed."""
    m, w = rows.shape
    buf = np.empty(m * w, np.uint8)
    off = np.zeros(m + 1, np.int64)
    more = np.array([45, 45, 77, 111, 114, 101, 45, 45], np.uint8)  # --More--
    p = 0
    for i in range(m):
        b = 0
        while b < w and space[rows[i, b]]:
            b += 1
        e = _rstrip_end(rows[i], w, space)
        if e - b >= 8:
            tail = True
            for j in range(8):
                if rows[i, e - 8 + j] != more[j]:
                    tail = False
                    break
            if tail:
                e = max(b, _rstrip_end(rows[i], e - 8, space))
        for c in range(b, e):
            buf[p + c - b] = rows[i, c]
        p += max(0, e - b)
        off[i + 1] = p
    return buf[:p], off


@njit
def status_texts(blocks: np.ndarray, space: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """status_lines of each block [M, 2, 80], as latin-1 bytes (buffer, offsets), and the length
    of each block's last line."""
    m, _, w = blocks.shape
    buf = np.empty(m * (2 * w + 1), np.uint8)
    off = np.zeros(m + 1, np.int64)
    last = np.zeros(m, np.int64)
    p = 0
    for i in range(m):
        e0 = _rstrip_end(blocks[i, 0], w, space)
        e1 = _rstrip_end(blocks[i, 1], w, space)
        last[i] = e1
        if e0 or e1:
            for c in range(e0):
                buf[p + c] = blocks[i, 0, c]
            p += e0
            buf[p] = 10
            p += 1
            for c in range(e1):
                buf[p + c] = blocks[i, 1, c]
            p += e1
        off[i + 1] = p
    return buf[:p], off, last


def decode_texts(buf: np.ndarray, off: np.ndarray) -> list[str]:
    big = buf.tobytes().decode("latin-1")
    o = off.tolist()
    return [big[a:b] for a, b in itertools.pairwise(o)]



@njit
def _blank(b) -> bool:
    return b == 32 or 9 <= b <= 13  # what bytes.strip() removes


@njit
def _marker_end(row: np.ndarray, s: int) -> int:
    """End of the window marker '(end)', '(n of m)' or '--More--' starting at ``row[s]``, or -1
    (screen._WINDOW_END_RE matched at one position)."""
    w = row.shape[0]
    if row[s] == 40:  # (
        if s + 4 < w and row[s + 1] == 101 and row[s + 2] == 110 and row[s + 3] == 100 and row[s + 4] == 41:
            return s + 5
        j = s + 1
        while j < w and 48 <= row[j] <= 57:
            j += 1
        if j == s + 1 or j + 4 > w:
            return -1
        if row[j] != 32 or row[j + 1] != 111 or row[j + 2] != 102 or row[j + 3] != 32:  # ' of '
            return -1
        k = j + 4
        while k < w and 48 <= row[k] <= 57:
            k += 1
        return k + 1 if k > j + 4 and k < w and row[k] == 41 else -1
    if (row[s] == 45 and s + 8 <= w and row[s + 1] == 45 and row[s + 2] == 77 and row[s + 3] == 111
            and row[s + 4] == 114 and row[s + 5] == 101 and row[s + 6] == 45 and row[s + 7] == 45):
        return s + 8
    return -1


@njit
def window_edges(chars: np.ndarray, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """screen.window_edge of each of ``frames`` (indices into screens [T, H, W]): (row, left column)
    arrays, row -1 where no window is drawn. The same rows are searched in the same order: from the
    bottom, each row's leftmost marker, which must end the row and have only blanks left of it."""
    m = frames.shape[0]
    rows = np.full(m, -1, np.int64)
    cols = np.zeros(m, np.int64)
    _, h, w = chars.shape
    for i in range(m):
        t = frames[i]
        for r in range(h - 1, 0, -1):
            start = -1
            end = -1
            for s in range(w):
                ch = chars[t, r, s]
                if ch == 40 or ch == 45:  # only '(' or '-' starts a marker
                    end = _marker_end(chars[t, r], s)
                    if end >= 0:
                        start = s
                        break
            if start < 0:
                continue
            row = chars[t, r]
            ok = True
            for c in range(end, w):
                if not _blank(row[c]):
                    ok = False
                    break
            for c in range(start):
                if not ok:
                    break
                if not _blank(row[c]):
                    ok = False
            if ok:
                rows[i] = r
                cols[i] = 0 if start == 1 else start
                break
    return rows, cols


@njit
def _status_rows_kernel(chars: np.ndarray, words: np.ndarray) -> np.ndarray:
    t, h, w = chars.shape
    out = np.full(t, h - 2, np.int64)
    hp = np.zeros(h, np.bool_)  # whether each row holds 'HP:', as of frame seen[row]
    seen = np.full(h, -2, np.int64)
    for i in range(t):
        for r in range(h - 1, 0, -1):
            # read in the frame before (rows above an early find are not) and unchanged since
            same = seen[r] == i - 1 and _same_row(words, i, r, i - 1)
            seen[r] = i
            if not same:
                hp[r] = False
                for c in range(w - 2):
                    if chars[i, r, c] == 72 and chars[i, r, c + 1] == 80 and chars[i, r, c + 2] == 58:
                        hp[r] = True
                        break
            if hp[r]:
                out[i] = r - 1
                break
    return out


def status_rows_of(chars: np.ndarray, words: np.ndarray | None = None) -> np.ndarray:
    """screen.status_rows of screens [T, H, W] larger than 24x80: the row above the lowest row
    (of rows 1..) holding 'HP:', else H - 2. Rows are searched from the bottom, and a row equal to
    the frame before's is not searched again."""
    chars = np.ascontiguousarray(chars, np.uint8)
    return _status_rows_kernel(chars, row_words(chars) if words is None else words)
