"""What every NetHack source shares: the tty fields and the language read off a 24x80 screen."""
from __future__ import annotations

import numpy as np

from ...format.schema import FieldSpec

ROWS, COLS = 24, 80

NETHACK_TTY_FIELDS = [
    FieldSpec("tty_chars", "uint8", (ROWS, COLS), "grid", "terminal characters, one byte per cell"),
    FieldSpec("tty_colors", "int8", (ROWS, COLS), "grid", "foreground colour per cell (NLE encoding)"),
    FieldSpec("tty_cursor", "uint8", (2,), "scalar", "cursor row, column"),
    FieldSpec("message", "string", (), "text", "message line (row 0)"),
    FieldSpec("status", "string", (), "text", "bottom status lines (rows 22-23), newline-joined"),
    FieldSpec("action", "int64", (), "action", "keypress byte, when logged"),
]


def _row_text(row: np.ndarray) -> str:
    return row.tobytes().decode("latin-1").rstrip()


def message_line(chars: np.ndarray) -> str:
    """Row 0 of a [24, 80] screen, trailing blanks removed."""
    return _row_text(chars[0])


def status_lines(chars: np.ndarray) -> str:
    """Rows 22 and 23, trailing blanks removed, joined by a newline ('' when both are blank)."""
    lines = [_row_text(chars[r]) for r in (ROWS - 2, ROWS - 1)]
    return "\n".join(lines) if any(lines) else ""
