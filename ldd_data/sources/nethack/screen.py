"""What every NetHack source shares: the tty fields and the language read off a 24x80 screen.

The same functions serve recordings (ttyrec) and live play (NLE), so a model trained on one sees
exactly the same fields on the other. Here: the fields, the per-screen readers (message line,
status lines, a window over the map) and ``language_fields``, which reads a whole batch with the
compiled passes of ``kernels`` and the status parsers of ``status``.
"""
from __future__ import annotations

import re
from typing import Any

import numpy as np
import pyarrow as pa

from ...format.schema import FieldSpec
from ..tty import COLS, MESSAGE_ROW, ROWS, STATUS_ROW
from .kernels import (SPACE, decode_texts, distinct, message_texts, row_words, status_rows_of, status_texts,
                      window_candidates, window_edges)
from .status import BOTTOM_KEYS, STAT_FIELDS, parse_distinct, parse_status

__all__ = ["NETHACK_TTY_FIELDS", "STAT_FIELDS", "language_fields", "message_line", "nethack_tty_fields",
           "overlay_text", "parse_status", "status_lines", "window_candidates", "window_edge"]

MORE = "--More--"


def nethack_tty_fields(rows: int = ROWS, cols: int = COLS) -> list[FieldSpec]:
    """The fields of a NetHack dataset whose screens are ``rows`` x ``cols`` (NLE's 24x80 unless
    ``ingest ttyrec --screen native`` keeps the recordings' own terminal)."""
    return [
        FieldSpec("tty_chars", "uint8", (rows, cols), "grid", "terminal characters, one byte per cell"),
        FieldSpec("tty_colors", "int8", (rows, cols), "grid", "foreground colour per cell (NLE encoding)"),
        FieldSpec("tty_cursor", "uint8", (2,), "scalar", "cursor row, column"),
        FieldSpec("message", "string", (), "text",
                  "message line (row 0) left of any window over it, without a trailing --More--"),
        FieldSpec("status", "string", (), "text",
                  "the two status lines (rows 22-23 of 24x80), newline-joined"),
        FieldSpec("overlay", "string", (), "text",
                  "text of a menu or window covering the map, when one is shown"),
        FieldSpec("dlvl", "int16", (), "scalar", "dungeon level, parsed from the status line"),
        FieldSpec("gold", "int32", (), "scalar", "gold ($), parsed"),
        FieldSpec("hp", "int32", (), "scalar", "hit points, parsed"),
        FieldSpec("hp_max", "int32", (), "scalar", "maximum hit points, parsed"),
        FieldSpec("pw", "int32", (), "scalar", "power, parsed"),
        FieldSpec("pw_max", "int32", (), "scalar", "maximum power, parsed"),
        FieldSpec("ac", "int16", (), "scalar", "armour class, parsed"),
        FieldSpec("xp_level", "int16", (), "scalar", "experience level, parsed"),
        FieldSpec("turn", "int64", (), "scalar", "game turn (T:), parsed when shown"),
        FieldSpec("hunger", "string", (), "text",
                  "hunger state when shown (Satiated, Hungry, Weak, Fainting, Fainted, Starved)"),
        FieldSpec("encumbrance", "string", (), "text", "encumbrance when shown (Burdened .. Overloaded)"),
        FieldSpec("condition", "string", (), "text",
                  "status conditions shown (Stone Slime Strngl FoodPois TermIll Blind Deaf Stun Conf Hallu "
                  "Lev Fly Ride), space-joined in that order"),
        FieldSpec("action", "int64", (), "action", "keypress byte, when logged"),
        FieldSpec("keys", "list<uint8>", (), "scalar",
                  "every key pressed while this screen was shown, in order (null when not logged)"),
        FieldSpec("key_times", "list<float64>", (), "scalar", "the time of each key in keys (seconds)"),
    ]


NETHACK_TTY_FIELDS = nethack_tty_fields()

# The last line of a NetHack tty menu or text window.
_WINDOW_END_RE = re.compile(rb"\((?:end|\d+ of \d+)\)|--More--")


def _row_text(row: np.ndarray) -> str:
    return row.tobytes().decode("latin-1").rstrip()


def window_edge(chars: np.ndarray) -> tuple[int, int] | None:
    """(row of its last line, left column) of a menu or text window drawn over the map, or None.

    NetHack's tty windows end in a line '(end)', '(n of m)' or '--More--' that starts at the
    window's left edge, and every line of the window starts at that column; they are drawn from
    row 0 down. A full-screen window puts its --More-- at column 1 and its text at column 0 (the
    map never uses column 0), so its edge is column 0. Row 0 alone is the message line, no window.
    """
    for r in range(chars.shape[0] - 1, 0, -1):
        row = chars[r].tobytes()
        m = _WINDOW_END_RE.search(row)
        if not m or row[m.end():].strip():
            continue
        col = m.start()
        if col and row[:col].strip():  # text left of the marker: part of the map, not a window edge
            continue
        return r, 0 if col == 1 else col
    return None


def _message(row: np.ndarray, left: int | None = None) -> str:
    """Row 0 up to column ``left`` (all of it) without blanks around it and a trailing --More--."""
    text = row[:left].tobytes().decode("latin-1").strip()
    if text.endswith(MORE):
        text = text[: -len(MORE)].rstrip()
    return text


def message_line(chars: np.ndarray) -> str:
    """Row 0 of a [24, 80] screen, blanks around it and a trailing --More-- removed.

    A --More-- prompt holds the message until a key is pressed, so each message of a sequence
    has frames of its own; stripping the prompt keeps the message text comparable across sources.
    A message may start with blanks (a farlook of an unexplored, blank square). Where a window
    covers the map (``window_edge``) the message is what row 0 holds left of the window, so it is
    empty under a full-screen window and stops where a menu over a stale message starts.
    """
    edge = window_edge(chars)
    return _message(chars[MESSAGE_ROW], None if edge is None else edge[1])


def status_rows(chars: np.ndarray, words: np.ndarray | None = None) -> np.ndarray:
    """The first of the two status rows of each screen [T, H, W]: 22 on a 24x80 screen (where
    NetHack and NLE draw them); on a larger terminal (a recording's native screen) the row above
    the lowest row showing 'HP:' (NetHack's bottom status line, wherever it was drawn for that
    size), else the last two rows. ``words``: ``kernels.row_words(chars)``, when the caller has them."""
    t, h, w = chars.shape
    if (h, w) == (ROWS, COLS):
        return np.full(t, STATUS_ROW, np.int64)
    return status_rows_of(np.ascontiguousarray(chars, np.uint8), words)  # compiled, from the bottom


def _status_blocks(chars: np.ndarray, words: np.ndarray | None = None) -> np.ndarray:
    """The two status rows of each screen [T, H, W], as [T, 2, W]."""
    if chars.shape[1:] == (ROWS, COLS):
        return chars[:, STATUS_ROW:]
    rows = status_rows(chars, words)
    return chars[np.arange(len(chars))[:, None], rows[:, None] + np.arange(2)]


def status_lines(chars: np.ndarray) -> str:
    """The status rows (``status_rows``: 22 and 23 of a 24x80 screen), trailing blanks removed,
    joined by a newline ('' when both are blank)."""
    lines = [_row_text(row) for row in _status_blocks(chars[None])[0]]
    return "\n".join(lines) if any(lines) else ""


def _overlay(chars: np.ndarray, edge: tuple[int, int] | None) -> str | None:
    if edge is None:
        return None
    r, col = edge
    lines = [chars[i, col:].tobytes().decode("latin-1").rstrip() for i in range(r)]
    return "\n".join(lines).strip("\n") or None


def overlay_text(chars: np.ndarray) -> str | None:
    """Text of a menu or text window drawn over the map (see ``window_edge``), or None: its lines
    from the window's left column, blank lines at its top and bottom dropped."""
    return _overlay(chars, window_edge(chars))


def language_fields(chars: np.ndarray, arrays: bool = False) -> dict[str, Any]:
    """All per-step language and parsed stats of a batch of screens [T, 24, 80] (or the native
    screens [T, H, W] of a larger terminal: the message and windows then keep their whole width,
    and the status rows are found where they were drawn).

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

    def per_step(values: list, inv: np.ndarray, take=None):
        if arrays:
            return pa.array(values, pa.string()).take(take if take is not None else pa.array(inv))
        return [values[i] for i in inv.tolist()]

    first, message_inv = distinct(chars[:, MESSAGE_ROW])
    messages = decode_texts(*message_texts(chars[first, MESSAGE_ROW], SPACE))
    words = row_words(chars)  # rows as uint64 words: the window and status-row searches compare them
    status = _status_blocks(chars, words)
    first, inv = distinct(status)
    take = pa.array(inv) if arrays else None
    blocks = np.ascontiguousarray(status[first])
    buf, off, last = status_texts(blocks, SPACE)
    texts = decode_texts(buf, off)
    out["status"] = per_step(texts, inv, take)
    vals, known, hunger, enc, cond, general = parse_distinct(blocks, last, texts, arrays)
    if arrays:  # one gather of every stat, then a column each
        vals_t, unknown_t = vals[inv].T.copy(), ~known[inv].T
    for j, k in enumerate(BOTTOM_KEYS):
        if arrays:
            out[k] = pa.array(vals_t[j], pa.int64(), mask=unknown_t[j])
        else:
            col = [v if ok else None for v, ok in zip(vals[:, j].tolist(), known[:, j].tolist())]
            for i, p in general.items():
                col[i] = p[k]
            out[k] = [col[i] for i in inv.tolist()]
    out["hunger"], out["encumbrance"] = per_step(hunger, inv, take), per_step(enc, inv, take)
    out["condition"] = per_step(cond, inv, take)
    # Windows: their edges found by a compiled twin of window_edge over the candidate frames; the
    # text of each distinct window read once. The message stops where the window starts.
    cand = np.flatnonzero(window_candidates(chars, words))
    edge_rows, edge_cols = window_edges(np.ascontiguousarray(chars, np.uint8), cand)
    has = edge_rows >= 0
    frames, edge_rows, edge_cols = cand[has].tolist(), edge_rows[has].tolist(), edge_cols[has].tolist()
    overlays: list = [None]
    overlay_inv = np.zeros(n, np.int64)
    if frames:
        message_inv = message_inv.copy()
    seen: dict = {}
    for i, r, col in zip(frames, edge_rows, edge_cols):
        key = (r, col, chars[i, :r, col:].tobytes())  # all that the window's text is read from
        j = seen.get(key)
        if j is None:
            j = seen[key] = len(overlays)
            overlays.append(_overlay(chars[i], (r, col)))
        overlay_inv[i] = j
        message_inv[i] = len(messages)
        messages.append(_message(chars[i, MESSAGE_ROW], col))
    out["message"] = per_step(messages, message_inv)
    out["overlay"] = per_step(overlays, overlay_inv)
    return {k: out[k] for k in ("message", "status") + STAT_FIELDS + ("overlay",)}
