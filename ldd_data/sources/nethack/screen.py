"""What every NetHack source shares: the tty fields and the language read off a 24x80 screen.

The same functions serve recordings (ttyrec) and live play (NLE), so a model trained on one sees
exactly the same fields on the other.
"""
from __future__ import annotations

import re
from typing import Any

import numpy as np
import pyarrow as pa

from ...jit import njit
from ...format.schema import FieldSpec

ROWS, COLS = 24, 80
MORE = "--More--"

NETHACK_TTY_FIELDS = [
    FieldSpec("tty_chars", "uint8", (ROWS, COLS), "grid", "terminal characters, one byte per cell"),
    FieldSpec("tty_colors", "int8", (ROWS, COLS), "grid", "foreground colour per cell (NLE encoding)"),
    FieldSpec("tty_cursor", "uint8", (2,), "scalar", "cursor row, column"),
    FieldSpec("message", "string", (), "text", "message line (row 0), without a trailing --More--"),
    FieldSpec("status", "string", (), "text", "bottom status lines (rows 22-23), newline-joined"),
    FieldSpec("overlay", "string", (), "text", "text of a menu or window covering the map, when one is shown"),
    FieldSpec("dlvl", "int16", (), "scalar", "dungeon level, parsed from the status line"),
    FieldSpec("gold", "int32", (), "scalar", "gold ($), parsed"),
    FieldSpec("hp", "int32", (), "scalar", "hit points, parsed"),
    FieldSpec("hp_max", "int32", (), "scalar", "maximum hit points, parsed"),
    FieldSpec("pw", "int32", (), "scalar", "power, parsed"),
    FieldSpec("pw_max", "int32", (), "scalar", "maximum power, parsed"),
    FieldSpec("ac", "int16", (), "scalar", "armour class, parsed"),
    FieldSpec("xp_level", "int16", (), "scalar", "experience level, parsed"),
    FieldSpec("turn", "int64", (), "scalar", "game turn (T:), parsed when shown"),
    FieldSpec("hunger", "string", (), "text", "hunger state when shown (Satiated, Hungry, Weak, Fainting, Fainted)"),
    FieldSpec("encumbrance", "string", (), "text", "encumbrance when shown (Burdened .. Overloaded)"),
    FieldSpec("action", "int64", (), "action", "keypress byte, when logged"),
]
STAT_FIELDS = ("dlvl", "gold", "hp", "hp_max", "pw", "pw_max", "ac", "xp_level", "turn", "hunger", "encumbrance")

HUNGER = ("Satiated", "Hungry", "Weak", "Fainting", "Fainted")
ENCUMBRANCE = ("Burdened", "Stressed", "Strained", "Overtaxed", "Overloaded")
# One pass over the status text: "Dlvl:1 $:0 HP:14(14) Pw:4(4) AC:4 Xp:1/0 T:4 Hungry Burdened"
_STAT_RE = re.compile(r"\b(Dlvl|HP|Pw|AC|Xp|Exp|HD|T):\s*(-?\d+)(?:\((\d+)\))?|\$:\s*(\d+)")
_STAT_KEY = {"Dlvl": "dlvl", "HP": "hp", "Pw": "pw", "AC": "ac", "Xp": "xp_level", "Exp": "xp_level",
             "HD": "xp_level", "T": "turn"}
# The usual bottom line in one match (NetHack 3.4-3.7 tty); anything else takes the general path.
_BOTTOM_RE = re.compile(r"Dlvl:(-?\d+) +\$:(\d+) +HP:(-?\d+)\((\d+)\) +Pw:(-?\d+)\((\d+)\) +AC:(-?\d+) +"
                        r"(?:Xp|Exp|HD):(\d+)(?:/-?\d+)?(?: +T:(\d+))?(.*)$")
_STATES = {w: ("hunger" if w in HUNGER else "encumbrance") for w in HUNGER + ENCUMBRANCE}
_STATE_RE = re.compile(r"\b(" + "|".join(HUNGER + ENCUMBRANCE) + r")\b")
# The last line of a NetHack tty menu or text window.
_WINDOW_END_RE = re.compile(rb"\((?:end|\d+ of \d+)\)|--More--")


def _row_text(row: np.ndarray) -> str:
    return row.tobytes().decode("latin-1").rstrip()


def message_line(chars: np.ndarray) -> str:
    """Row 0 of a [24, 80] screen, trailing blanks and a trailing --More-- removed.

    A --More-- prompt holds the message until a key is pressed, so each message of a sequence
    has frames of its own; stripping the prompt keeps the message text comparable across sources.
    Messages start at column 0; a row 0 that starts with a blank is the top of a window drawn
    further right (its text goes to ``overlay``), so the message is then empty.
    """
    if chars[0, 0] == 32:
        return ""
    text = _row_text(chars[0])
    if text.endswith(MORE):
        text = text[: -len(MORE)].rstrip()
    return text


def status_lines(chars: np.ndarray) -> str:
    """Rows 22 and 23, trailing blanks removed, joined by a newline ('' when both are blank)."""
    lines = [_row_text(chars[r]) for r in (ROWS - 2, ROWS - 1)]
    return "\n".join(lines) if any(lines) else ""


def parse_status(status: str) -> dict[str, Any]:
    """Stats shown on the status lines; None for what is not shown."""
    out: dict[str, Any] = dict.fromkeys(STAT_FIELDS)
    if not status:
        return out
    last = status.rsplit("\n", 1)[-1]
    m = _BOTTOM_RE.search(last)
    if m:
        g = m.groups()
        (out["dlvl"], out["gold"], out["hp"], out["hp_max"], out["pw"], out["pw_max"], out["ac"],
         out["xp_level"]) = map(int, g[:8])
        out["turn"] = int(g[8]) if g[8] is not None else None
        for w in g[9].split():
            group = _STATES.get(w)
            if group and out[group] is None:
                out[group] = w
        return out
    for m in _STAT_RE.finditer(status):
        if m.group(4) is not None:
            out["gold"] = int(m.group(4))
            continue
        key = _STAT_KEY[m.group(1)]
        if out[key] is None:  # first mention wins (HD after a polymorph shows before nothing else)
            out[key] = int(m.group(2))
            if key in ("hp", "pw") and m.group(3) is not None:
                out[key + "_max"] = int(m.group(3))
    for m in _STATE_RE.finditer(status.rsplit("\n", 1)[-1]):
        group = "hunger" if m.group(1) in HUNGER else "encumbrance"
        out[group] = out[group] or m.group(1)
    return out


def overlay_text(chars: np.ndarray) -> str | None:
    """Text of a menu or text window drawn over the map, or None.

    NetHack's tty windows end in a line '(end)', '(n of m)' or '--More--' that starts at the
    window's left edge; every line of the window starts at that column. Row 0 alone is the message
    line, not a window.
    """
    for r in range(ROWS - 1, 0, -1):
        row = chars[r].tobytes()
        m = _WINDOW_END_RE.search(row)
        if not m or row[m.end():].strip():
            continue
        col = m.start()
        if col and row[:col].strip():  # text left of the marker: part of the map, not a window edge
            continue
        lines = [chars[i, col:].tobytes().decode("latin-1").rstrip() for i in range(0, r)]
        while lines and not lines[0]:
            lines.pop(0)
        text = "\n".join(lines).strip("\n")
        return text or None
    return None


# Python's str.isspace over latin-1: what rstrip() removes from a decoded row.
_SPACE = np.array([chr(i).isspace() for i in range(256)], np.bool_)


@njit
def _row_marker(row: np.ndarray) -> bool:
    """Whether one screen row holds '(end)', '--More--' or ' of '. Keyed on the byte of each
    marker that maps rarely show (')', 'M', 'f'), not on '-' or '(' (walls and items)."""
    w = row.shape[0]
    for c in range(1, w):
        ch = row[c]
        if ch == 41:  # (end)
            if (c >= 4 and row[c - 4] == 40 and row[c - 3] == 101 and row[c - 2] == 110
                    and row[c - 1] == 100):
                return True
        elif ch == 77:  # --More--
            if (c >= 2 and c + 5 < w and row[c - 2] == 45 and row[c - 1] == 45 and row[c + 1] == 111
                    and row[c + 2] == 114 and row[c + 3] == 101 and row[c + 4] == 45 and row[c + 5] == 45):
                return True
        elif ch == 102:  # ' of ' as in (2 of 3)
            if c >= 2 and c + 1 < w and row[c - 2] == 32 and row[c - 1] == 111 and row[c + 1] == 32:
                return True
    return False


def _words(block: np.ndarray) -> np.ndarray:
    """Blocks [T, R, W] of bytes as [T, R, ceil(W / 8)] uint64 words (zero padded), for compares."""
    block = np.ascontiguousarray(block, np.uint8)
    w = block.shape[-1]
    if w % 8:
        pad = np.zeros(block.shape[:-1] + (8 - w % 8,), np.uint8)
        block = np.concatenate([block, pad], axis=-1)
    return block.view(np.uint64)


@njit
def _window_kernel(chars: np.ndarray, words: np.ndarray) -> np.ndarray:
    n, h, _ = chars.shape
    out = np.zeros(n, np.bool_)
    rows = np.zeros(h, np.bool_)
    for t in range(n):
        found = False
        for r in range(1, h):
            if t > 0:
                same = True
                for c in range(words.shape[2]):
                    if words[t, r, c] != words[t - 1, r, c]:
                        same = False
                        break
                if same:
                    found |= rows[r]
                    continue
            rows[r] = _row_marker(chars[t, r])
            found |= rows[r]
        out[t] = found
    return out


def window_candidates(chars: np.ndarray) -> np.ndarray:
    """Frames [T, 24, 80] whose rows 1.. hold '(end)', '--More--' or ' of ' (a window's last line).

    A row's answer depends on the row alone, and most rows repeat from the frame before, so only
    the rows that changed are searched."""
    chars = np.ascontiguousarray(chars, np.uint8)
    return _window_kernel(chars, _words(chars))


@njit
def _distinct_kernel(words: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n, k = words.shape
    inverse = np.empty(n, np.int64)
    first = np.empty(n, np.int64)
    size = 16
    while size < 2 * n:
        size *= 2
    table = np.full(size, -1, np.int64)  # open addressing: slot -> distinct id
    m = 0
    for t in range(n):
        if t > 0:
            same = True
            for c in range(k):
                if words[t, c] != words[t - 1, c]:
                    same = False
                    break
            if same:
                inverse[t] = inverse[t - 1]
                continue
        h = np.uint64(1469598103934665603)
        for c in range(k):
            h = (h ^ words[t, c]) * np.uint64(1099511628211)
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
            r = first[d]
            same = True
            for c in range(k):
                if words[t, c] != words[r, c]:
                    same = False
                    break
            if same:
                inverse[t] = d
                break
            slot = (slot + 1) & (size - 1)
    return first[:m].copy(), inverse


def _distinct(block: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(first frame showing each distinct block, in order of appearance; inverse) for blocks
    [T, ...] of bytes. Compiled: a frame equal to the one before costs one compare, the others a
    hash lookup (with a full compare, so it is exact)."""
    n = len(block)
    flat = np.ascontiguousarray(block, np.uint8).reshape(n, 1, -1)
    with np.errstate(over="ignore"):  # the hash wraps (what uncompiled numpy warns about)
        return _distinct_kernel(_words(flat).reshape(n, -1))


@njit
def _rstrip_end(row: np.ndarray, end: int, space: np.ndarray) -> int:
    while end > 0 and space[row[end - 1]]:
        end -= 1
    return end


@njit
def _message_texts(rows: np.ndarray, space: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """message_line of each row [M, 80], as latin-1 bytes (buffer, offsets)."""
    m, w = rows.shape
    buf = np.empty(m * w, np.uint8)
    off = np.zeros(m + 1, np.int64)
    more = np.array([45, 45, 77, 111, 114, 101, 45, 45], np.uint8)  # --More--
    p = 0
    for i in range(m):
        e = 0
        if rows[i, 0] != 32:
            e = _rstrip_end(rows[i], w, space)
            if e >= 8:
                tail = True
                for j in range(8):
                    if rows[i, e - 8 + j] != more[j]:
                        tail = False
                        break
                if tail:
                    e = _rstrip_end(rows[i], e - 8, space)
        for c in range(e):
            buf[p + c] = rows[i, c]
        p += e
        off[i + 1] = p
    return buf[:p], off


@njit
def _status_texts(blocks: np.ndarray, space: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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


def _decode_texts(buf: np.ndarray, off: np.ndarray) -> list[str]:
    big = buf.tobytes().decode("latin-1")
    o = off.tolist()
    return [big[a:b] for a, b in zip(o[:-1], o[1:])]


# The compiled parse of the usual bottom line: _BOTTOM_RE, on bytes. Its outputs, in this order:
_BOTTOM_KEYS = ("dlvl", "gold", "hp", "hp_max", "pw", "pw_max", "ac", "xp_level", "turn")
_MAX_DIGITS = 18  # longer digit runs would overflow int64: such lines are left to Python
_NO, _LONG = -1, -2  # no match here; a number too long (the whole line goes to parse_status)
_L_DLVL, _L_GOLD, _L_HP, _L_PW, _L_AC = (np.frombuffer(w, np.uint8) for w in (b"Dlvl:", b"$:", b"HP:", b"Pw:", b"AC:"))
_L_XP, _L_EXP, _L_HD, _L_T = (np.frombuffer(w, np.uint8) for w in (b"Xp:", b"Exp:", b"HD:", b"T:"))
_WORDS = np.zeros((len(HUNGER + ENCUMBRANCE), 16), np.uint8)
_WORD_LEN = np.array([len(w) for w in HUNGER + ENCUMBRANCE], np.int64)
for _i, _w in enumerate(HUNGER + ENCUMBRANCE):
    _WORDS[_i, :len(_w)] = np.frombuffer(_w.encode(), np.uint8)
del _i, _w


@njit
def _lit(s: np.ndarray, i: int, end: int, lit: np.ndarray) -> bool:
    if i < 0 or i + lit.shape[0] > end:
        return False
    for j in range(lit.shape[0]):
        if s[i + j] != lit[j]:
            return False
    return True


@njit
def _int(s: np.ndarray, i: int, end: int, signed: bool) -> tuple[int, int]:
    """(value, position after it) of the digits (after an optional '-') at s[i:]; (0, _NO) when
    there are none, (0, _LONG) when there are too many."""
    j = i + 1 if signed and i < end and s[i] == 45 else i
    k, v = j, 0
    while k < end and 48 <= s[k] <= 57:
        v = v * 10 + (int(s[k]) - 48)  # int(): plain Python would keep uint8
        k += 1
    if k == j:
        return 0, _NO
    if k - j > _MAX_DIGITS:
        return 0, _LONG
    return (-v if j > i else v), k


@njit
def _blanks(s: np.ndarray, i: int, end: int) -> int:
    """Position after one or more blanks at s[i:], or _NO."""
    j = i
    while j < end and s[j] == 32:
        j += 1
    return j if j > i else _NO


@njit
def _field(s, i, end, lit, signed, vals, slot) -> int:
    """lit, then a number into vals[slot]; the position after, or _NO / _LONG."""
    if not _lit(s, i, end, lit):
        return _NO
    v, i = _int(s, i + lit.shape[0], end, signed)
    if i >= 0:
        vals[slot] = v
    return i


@njit
def _paren(s, i, end, vals, slot) -> int:
    """'(' digits ')' into vals[slot]."""
    if i < 0 or i >= end or s[i] != 40:
        return i if i < 0 else _NO
    v, i = _int(s, i + 1, end, False)
    if i < 0:
        return i
    if i >= end or s[i] != 41:
        return _NO
    vals[slot] = v
    return i + 1


@njit
def _bottom_at(s: np.ndarray, i: int, end: int, vals: np.ndarray) -> int:
    """_BOTTOM_RE matched at s[i:end] (printable ASCII: a digit is 0-9, '.' is anything, the blank
    the only whitespace): the start of its (.*) group, _NO, or _LONG. Fills vals[0:9]; vals[8]
    (the turn) is left alone when no T: is shown. Each part of the pattern is followed by a
    different literal, so the regex never backtracks and one left-to-right pass decides."""
    i = _field(s, i, end, _L_DLVL, True, vals, 0)
    for lit, signed, slot, paren in ((_L_GOLD, False, 1, False), (_L_HP, True, 2, True),
                                     (_L_PW, True, 4, True), (_L_AC, True, 6, False)):
        if i < 0:
            return i
        i = _blanks(s, i, end)
        if i < 0:
            return i
        i = _field(s, i, end, lit, signed, vals, slot)
        if paren:
            i = _paren(s, i, end, vals, slot + 1)
    if i < 0:
        return i
    i = _blanks(s, i, end)
    if i < 0:
        return i
    if _lit(s, i, end, _L_XP):
        i = _field(s, i, end, _L_XP, False, vals, 7)
    elif _lit(s, i, end, _L_EXP):
        i = _field(s, i, end, _L_EXP, False, vals, 7)
    else:
        i = _field(s, i, end, _L_HD, False, vals, 7)
    if i < 0:
        return i
    if i < end and s[i] == 47:  # (?:/-?\d+)? : taken only when digits follow
        _, j = _int(s, i + 1, end, True)
        if j == _LONG:
            return j
        if j >= 0:
            i = j
    j = _blanks(s, i, end)
    if j >= 0 and _lit(s, j, end, _L_T):  # (?: +T:(\d+))?
        v, k = _int(s, j + 2, end, False)
        if k == _LONG:
            return k
        if k >= 0:
            vals[8] = v
            i = k
    return i


@njit
def _parse_bottoms(blocks: np.ndarray, last: np.ndarray) -> tuple:
    """parse_status's fast path for status blocks [M, 2, W] whose last line is ``last`` bytes long:
    (values [M, 9] in _BOTTOM_KEYS order, turn shown [M], hunger [M], encumbrance [M], ok [M]);
    hunger and encumbrance index HUNGER and ENCUMBRANCE (-1: not shown). ok is False where
    _BOTTOM_RE does not match or the line is unusual (not printable ASCII, a number too long):
    parse_status reads those."""
    m = blocks.shape[0]
    vals = np.zeros((m, 9), np.int64)
    has_turn = np.zeros(m, np.bool_)
    hunger = np.full(m, -1, np.int8)
    enc = np.full(m, -1, np.int8)
    ok = np.zeros(m, np.bool_)
    for i in range(m):
        s = blocks[i, 1]
        end = last[i]
        plain = True
        for c in range(end):
            if s[c] < 32 or s[c] > 126:
                plain = False
                break
        if not plain:
            continue
        rest = _NO
        for p in range(end):  # search: the leftmost start that matches
            if s[p] == 68:  # 'D'
                vals[i, 8] = -1  # turns are unsigned: -1 marks "no T:"
                rest = _bottom_at(s, p, end, vals[i])
                if rest != _NO:
                    break
        if rest < 0:
            continue
        ok[i] = True
        has_turn[i] = vals[i, 8] >= 0
        if not has_turn[i]:
            vals[i, 8] = 0
        # (.*) split on blanks; the first word of each group wins
        j = rest
        while j < end:
            while j < end and s[j] == 32:
                j += 1
            k = j
            while k < end and s[k] != 32:
                k += 1
            for w in range(_WORDS.shape[0]):
                if _WORD_LEN[w] == k - j and _lit(s, j, k, _WORDS[w, :_WORD_LEN[w]]):
                    if w < 5 and hunger[i] < 0:
                        hunger[i] = w
                    elif w >= 5 and enc[i] < 0:
                        enc[i] = w - 5
                    break
            j = k
    return vals, has_turn, hunger, enc, ok


NUMERIC_STATS = tuple(k for k in STAT_FIELDS if k not in ("hunger", "encumbrance"))


def _parse_distinct(blocks: np.ndarray, last: np.ndarray, texts: list[str], arrays: bool) -> tuple:
    """Stats of distinct status blocks: (values [M, 9], known [M, 9], hunger list, encumbrance
    list, {index: parse_status dict} for the blocks the kernel left to Python). Their values go
    into the arrays only with ``arrays`` (an int64 overflow raises there, as np.array would)."""
    vals, has_turn, hi, ei, ok = _parse_bottoms(blocks, last)
    known = np.repeat(ok[:, None], 9, axis=1)
    known[:, 8] &= has_turn
    hunger = [HUNGER[k] if k >= 0 else None for k in hi.tolist()]
    enc = [ENCUMBRANCE[k] if k >= 0 else None for k in ei.tolist()]
    general = {}
    for i in np.flatnonzero(~ok).tolist():
        p = general[i] = parse_status(texts[i])
        hunger[i], enc[i] = p["hunger"], p["encumbrance"]
        if arrays:
            for j, k in enumerate(_BOTTOM_KEYS):
                v = p[k]
                known[i, j] = v is not None
                vals[i, j] = 0 if v is None else v
    return vals, known, hunger, enc, general


def language_fields(chars: np.ndarray, arrays: bool = False) -> dict[str, Any]:
    """All per-step language and parsed stats of a batch of screens [T, 24, 80].

    Vectorised: each distinct message row and status block is read once (compiled kernels cut the
    text and parse the usual status line; parse_status takes the rest), and window markers are
    searched in the whole batch in one compiled pass. With ``arrays=True`` every field comes as an
    Arrow array (null = not shown), which the writer takes without a per-step Python loop;
    otherwise as a list.
    """
    n = len(chars)
    if n == 0:
        return {k: [] for k in ("message", "status", "overlay") + STAT_FIELDS}
    chars = np.ascontiguousarray(chars)
    out: dict[str, Any] = {}

    def per_step(values: list, inv: np.ndarray):
        if arrays:
            return pa.array(values, pa.string()).take(pa.array(inv))
        return [values[i] for i in inv.tolist()]

    first, inv = _distinct(chars[:, 0])
    out["message"] = per_step(_decode_texts(*_message_texts(chars[first, 0], _SPACE)), inv)
    first, inv = _distinct(chars[:, ROWS - 2:])
    blocks = chars[first, ROWS - 2:]
    buf, off, last = _status_texts(blocks, _SPACE)
    texts = _decode_texts(buf, off)
    out["status"] = per_step(texts, inv)
    vals, known, hunger, enc, general = _parse_distinct(blocks, last, texts, arrays)
    for j, k in enumerate(_BOTTOM_KEYS):
        if arrays:
            out[k] = pa.array(vals[inv, j], pa.int64(), mask=~known[inv, j])
        else:
            col = [v if ok else None for v, ok in zip(vals[:, j].tolist(), known[:, j].tolist())]
            for i, p in general.items():
                col[i] = p[k]
            out[k] = [col[i] for i in inv.tolist()]
    out["hunger"], out["encumbrance"] = per_step(hunger, inv), per_step(enc, inv)
    overlay: list = [None] * n
    for i in np.flatnonzero(window_candidates(chars)).tolist():
        overlay[i] = overlay_text(chars[i])
    out["overlay"] = pa.array(overlay, pa.string()) if arrays else overlay
    return {k: out[k] for k in ("message", "status") + STAT_FIELDS + ("overlay",)}
