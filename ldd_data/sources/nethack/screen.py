"""What every NetHack source shares: the tty fields and the language read off a 24x80 screen.

The same functions serve recordings (ttyrec) and live play (NLE), so a model trained on one sees
exactly the same fields on the other.
"""
from __future__ import annotations

import re
from typing import Any

import numpy as np

from ..._jit import njit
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


@njit
def window_candidates(chars: np.ndarray) -> np.ndarray:
    """Frames [T, 24, 80] whose rows 1.. hold '(end)', '--More--' or ' of ' (a window's last line)."""
    n = chars.shape[0]
    out = np.zeros(n, np.bool_)
    for t in range(n):
        found = False
        for r in range(1, chars.shape[1]):
            if found:
                break
            for c in range(chars.shape[2] - 2):
                ch = chars[t, r, c]
                if ch == 40 and c + 4 < chars.shape[2]:  # (end)
                    if (chars[t, r, c + 1] == 101 and chars[t, r, c + 2] == 110 and chars[t, r, c + 3] == 100
                            and chars[t, r, c + 4] == 41):
                        found = True
                        break
                elif ch == 45 and c + 7 < chars.shape[2]:  # --More--
                    if (chars[t, r, c + 1] == 45 and chars[t, r, c + 2] == 77 and chars[t, r, c + 3] == 111
                            and chars[t, r, c + 4] == 114 and chars[t, r, c + 5] == 101
                            and chars[t, r, c + 6] == 45 and chars[t, r, c + 7] == 45):
                        found = True
                        break
                elif ch == 111 and c > 0:  # ' of ' as in (2 of 3); keyed on the rarer 'o', not the blank
                    if chars[t, r, c - 1] == 32 and chars[t, r, c + 1] == 102 and chars[t, r, c + 2] == 32:
                        found = True
                        break
        out[t] = found
    return out


def _unique_rows(block: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(index of the first frame showing each distinct block, inverse) for blocks [T, ...] of bytes."""
    flat = np.ascontiguousarray(block).reshape(len(block), -1)
    keys = flat.view(np.dtype((np.void, flat.shape[1]))).ravel()
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    return first, inverse.ravel()


NUMERIC_STATS = tuple(k for k in STAT_FIELDS if k not in ("hunger", "encumbrance"))


def language_fields(chars: np.ndarray, arrays: bool = False) -> dict[str, list]:
    """All per-step language and parsed stats of a batch of screens [T, 24, 80].

    Vectorised: each distinct message row and status block is decoded and parsed once (numpy
    finds them), and window markers are searched in the whole batch in one compiled pass. With
    ``arrays=True`` the numeric stats come as numpy masked arrays (masked = not shown), which the
    writer takes without a per-step Python loop.
    """
    n = len(chars)
    out: dict[str, list] = {}
    if n == 0:
        return {k: [] for k in ("message", "status", "overlay") + STAT_FIELDS}
    first, inv = _unique_rows(chars[:, 0])
    msgs = [message_line(chars[i]) for i in first]
    out["message"] = [msgs[i] for i in inv]
    first, inv = _unique_rows(chars[:, ROWS - 2:])
    texts = [status_lines(chars[i]) for i in first]
    parsed = [parse_status(t) for t in texts]
    out["status"] = [texts[i] for i in inv]
    for k in STAT_FIELDS:
        values = [p[k] for p in parsed]
        if arrays and k in NUMERIC_STATS:
            known = np.array([v is not None for v in values])
            vals = np.array([0 if v is None else v for v in values], np.int64)
            out[k] = np.ma.masked_array(vals[inv], mask=~known[inv])
        else:
            out[k] = [values[i] for i in inv]
    overlay: list = [None] * n
    candidates = np.nonzero(window_candidates(np.ascontiguousarray(chars)))[0]
    for i in candidates:
        overlay[i] = overlay_text(chars[i])
    out["overlay"] = overlay
    return out
