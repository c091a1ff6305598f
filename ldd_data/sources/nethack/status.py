"""Reading NetHack's status lines: the stats they show, in Python and compiled.

``parse_status`` reads any status text (the reference, and the general path). The usual bottom
line (NetHack 3.4-3.7 tty) is also parsed by a compiled kernel (``parse_bottoms``) that reads a
batch of status blocks at once; ``parse_distinct`` combines the two for the batch reader in
``screen``. Tests require both to agree.
"""
from __future__ import annotations

import re
from typing import Any

import numpy as np

from ...jit import njit

STAT_FIELDS = ("dlvl", "gold", "hp", "hp_max", "pw", "pw_max", "ac", "xp_level", "turn", "hunger",
               "encumbrance", "condition")
NUMERIC_STATS = tuple(k for k in STAT_FIELDS if k not in ("hunger", "encumbrance", "condition"))

# NetHack 3.6's words (botl.c): every hunger state but "Not hungry" (never shown), every
# encumbrance, and the status conditions in the order the bottom line shows them.
HUNGER = ("Satiated", "Hungry", "Weak", "Fainting", "Fainted", "Starved")
ENCUMBRANCE = ("Burdened", "Stressed", "Strained", "Overtaxed", "Overloaded")
CONDITIONS = ("Stone", "Slime", "Strngl", "FoodPois", "TermIll", "Blind", "Deaf", "Stun", "Conf", "Hallu",
              "Lev", "Fly", "Ride")
# One pass over the status text: "Dlvl:1 $:0 HP:14(14) Pw:4(4) AC:4 Xp:1/0 T:4 Hungry Burdened"
_STAT_RE = re.compile(r"\b(Dlvl|HP|Pw|AC|Xp|Exp|HD|T):\s*(-?\d+)(?:\((\d+)\))?|\$:\s*(\d+)")
_STAT_KEY = {"Dlvl": "dlvl", "HP": "hp", "Pw": "pw", "AC": "ac", "Xp": "xp_level", "Exp": "xp_level",
             "HD": "xp_level", "T": "turn"}
# The usual bottom line in one match (NetHack 3.4-3.7 tty); anything else takes the general path.
_BOTTOM_RE = re.compile(r"Dlvl:(-?\d+) +\$:(\d+) +HP:(-?\d+)\((\d+)\) +Pw:(-?\d+)\((\d+)\) +AC:(-?\d+) +"
                        r"(?:Xp|Exp|HD):(\d+)(?:/-?\d+)?(?: +T:(\d+))?(.*)$")
_STATES = {**dict.fromkeys(HUNGER, "hunger"), **dict.fromkeys(ENCUMBRANCE, "encumbrance"),
           **dict.fromkeys(CONDITIONS, "condition")}
_STATE_RE = re.compile(r"\b(" + "|".join(HUNGER + ENCUMBRANCE + CONDITIONS) + r")\b")


def _conditions(words) -> str | None:
    """The conditions among ``words``, space-joined in NetHack's order (None when none)."""
    shown = set(words)
    return " ".join(c for c in CONDITIONS if c in shown) or None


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
        words = g[9].split()
        for w in words:
            group = _STATES.get(w)
            if group and group != "condition" and out[group] is None:
                out[group] = w
        out["condition"] = _conditions(words)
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
    words = [m.group(1) for m in _STATE_RE.finditer(status.rsplit("\n", 1)[-1])]
    for w in words:
        group = _STATES[w]
        if group != "condition":
            out[group] = out[group] or w
    out["condition"] = _conditions(words)
    return out


# The compiled parse of the usual bottom line: _BOTTOM_RE, on bytes. Its outputs, in this order:
BOTTOM_KEYS = ("dlvl", "gold", "hp", "hp_max", "pw", "pw_max", "ac", "xp_level", "turn")
_MAX_DIGITS = 18  # longer digit runs would overflow int64: such lines are left to Python
_NO, _LONG = -1, -2  # no match here; a number too long (the whole line goes to parse_status)
_L_DLVL, _L_GOLD, _L_HP, _L_PW, _L_AC = (np.frombuffer(w, np.uint8)
                                          for w in (b"Dlvl:", b"$:", b"HP:", b"Pw:", b"AC:"))
_L_XP, _L_EXP, _L_HD, _L_T = (np.frombuffer(w, np.uint8) for w in (b"Xp:", b"Exp:", b"HD:", b"T:"))
_ALL_WORDS = HUNGER + ENCUMBRANCE + CONDITIONS
_WORDS = np.zeros((len(_ALL_WORDS), 16), np.uint8)
_WORD_LEN = np.array([len(w) for w in _ALL_WORDS], np.int64)
_N_HUNGER, _N_ENC = len(HUNGER), len(ENCUMBRANCE)
for _i, _w in enumerate(_ALL_WORDS):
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
def parse_bottoms(blocks: np.ndarray, last: np.ndarray) -> tuple:
    """parse_status's fast path for status blocks [M, 2, W] whose last line is ``last`` bytes long:
    (values [M, 9] in BOTTOM_KEYS order, turn shown [M], hunger [M], encumbrance [M], conditions
    [M], ok [M]); hunger and encumbrance index HUNGER and ENCUMBRANCE (-1: not shown), conditions
    is a bit mask over CONDITIONS. ok is False where
    _BOTTOM_RE does not match or the line is unusual (not printable ASCII, a number too long):
    parse_status reads those."""
    m = blocks.shape[0]
    vals = np.zeros((m, 9), np.int64)
    has_turn = np.zeros(m, np.bool_)
    hunger = np.full(m, -1, np.int8)
    enc = np.full(m, -1, np.int8)
    cond = np.zeros(m, np.int32)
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
                    if w < _N_HUNGER:
                        if hunger[i] < 0:
                            hunger[i] = w
                    elif w < _N_HUNGER + _N_ENC:
                        if enc[i] < 0:
                            enc[i] = w - _N_HUNGER
                    else:
                        cond[i] |= 1 << (w - _N_HUNGER - _N_ENC)
                    break
            j = k
    return vals, has_turn, hunger, enc, cond, ok


def parse_distinct(blocks: np.ndarray, last: np.ndarray, texts: list[str], arrays: bool) -> tuple:
    """Stats of distinct status blocks: (values [M, 9], known [M, 9], hunger list, encumbrance
    list, condition list, {index: parse_status dict} for the blocks the kernel left to Python).
    Their values go into the arrays only with ``arrays`` (an int64 overflow raises there, as
    np.array would)."""
    vals, has_turn, hi, ei, ci, ok = parse_bottoms(blocks, last)
    known = np.repeat(ok[:, None], 9, axis=1)
    known[:, 8] &= has_turn
    hunger = [HUNGER[k] if k >= 0 else None for k in hi.tolist()]
    enc = [ENCUMBRANCE[k] if k >= 0 else None for k in ei.tolist()]
    names: dict[int, str | None] = {0: None}
    cond = []
    for mask in ci.tolist():
        if mask not in names:
            names[mask] = " ".join(c for b, c in enumerate(CONDITIONS) if mask >> b & 1)
        cond.append(names[mask])
    general = {}
    for i in np.flatnonzero(~ok).tolist():
        p = general[i] = parse_status(texts[i])
        hunger[i], enc[i], cond[i] = p["hunger"], p["encumbrance"], p["condition"]
        if arrays:
            for j, k in enumerate(BOTTOM_KEYS):
                v = p[k]
                known[i, j] = v is not None
                vals[i, j] = 0 if v is None else v
    return vals, known, hunger, enc, cond, general

