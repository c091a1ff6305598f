"""What the decoder hands back: :class:`FrameBatch`, consecutive frames of one game and their events.

``decoder`` documents what the arrays mean; ``Batch`` is the batch being filled.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..tty import COLS, ROWS

__all__ = ["KEY_DTYPE", "SCORE_DTYPE", "Batch", "FrameBatch"]

KEY_DTYPE = np.dtype([("frame", np.int64), ("key", np.uint8), ("timestamp", np.float64),
                      ("score", np.int32)])
SCORE_DTYPE = np.dtype([("frame", np.int64), ("score", np.int32), ("timestamp", np.float64)])


@dataclass
class FrameBatch:
    """Up to ``batch_size`` consecutive frames of one game, starting at global frame ``start``.

    Per-frame arrays (length n): ``tty_chars [n,24,80] uint8``, ``tty_colors [n,24,80] int8``,
    ``tty_cursor [n,2] uint8``, ``timestamp [n] float64``, ``action [n] int16`` (-1: no key),
    ``score [n] int32`` (-1: unknown), ``part [n] int16``, ``tty_background [n,24,80] int8`` or
    None, ``native [n,H,W] uint8`` (with ``decode(native=True)``, for a part wider or taller than
    24x80: the characters of the whole terminal, which the crop cuts; else None).
    Events: ``keys`` (KEY_DTYPE: global frame index, key byte, time, and the last score
    logged before the key or -1; frame -1 = pressed before the first frame) and ``scores``
    (SCORE_DTYPE), those belonging to frames of this batch (events before the first frame come
    with the first batch).
    """

    start: int
    tty_chars: np.ndarray
    tty_colors: np.ndarray
    tty_cursor: np.ndarray
    timestamp: np.ndarray
    action: np.ndarray
    score: np.ndarray
    part: np.ndarray
    keys: np.ndarray
    scores: np.ndarray
    tty_background: np.ndarray | None = None
    native: np.ndarray | None = None
    terminal: tuple[int, int] | None = None
    """(rows, cols) of the terminal these frames were emulated at (one size per batch)."""

    def __len__(self) -> int:
        return len(self.timestamp)

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-frame arrays by name (what a writer appends as steps)."""
        d = {"tty_chars": self.tty_chars, "tty_colors": self.tty_colors,
             "tty_cursor": self.tty_cursor, "timestamp": self.timestamp,
             "action": self.action, "score": self.score, "part": self.part}
        if self.tty_background is not None:
            d["tty_background"] = self.tty_background
        return d

    def by_keypress(self) -> dict[str, np.ndarray]:
        """One row per logged key (NLE's dataset view of v2/v3 files): the frame on screen when
        the key was pressed, the key as ``action``, the key record's ``timestamp`` and the last
        score logged before the key (NLE's ``scores``). Keys pressed before the first frame are
        left out."""
        k = self.keys[self.keys["frame"] >= 0]
        i = k["frame"] - self.start
        d = {"tty_chars": self.tty_chars[i], "tty_colors": self.tty_colors[i],
             "tty_cursor": self.tty_cursor[i], "timestamp": k["timestamp"].copy(),
             "action": k["key"].astype(np.int16), "score": k["score"].copy(),
             "frame": k["frame"].copy(), "part": self.part[i]}
        if self.tty_background is not None:
            d["tty_background"] = self.tty_background[i]
        if self.native is not None:
            d["native"] = self.native[i]
        return d


class Batch:
    """The batch being filled."""

    def __init__(self, start: int, B: int, background: bool, terminal: tuple[int, int] | None = None,
                 native: bool = False, screen: tuple[int, int] = (ROWS, COLS)):
        """``terminal``: the size emulated; with ``native``, the whole terminal's characters are
        kept too where it is larger than ``screen``, the size of the frames."""
        self.start, self.B = start, B
        self.terminal = terminal
        big = terminal is not None and (terminal[0] > screen[0] or terminal[1] > screen[1])
        self.native = np.empty((B, *terminal), np.uint8) if native and big else None
        self.chars = np.empty((B, *screen), np.uint8)
        self.colors = np.empty((B, *screen), np.int8)
        self.bg = np.empty((B, *screen), np.int8) if background else None
        self.cursor = np.empty((B, 2), np.uint8)
        self.ts = np.empty(B, np.float64)
        self.action = np.full(B, -1, np.int16)
        self.score = np.full(B, -1, np.int32)
        self.part = np.empty(B, np.int16)
        self.keys: list[np.ndarray] = []
        self.scores: list[np.ndarray] = []
        self.n = 0

    def events(self) -> bool:
        return bool(self.keys or self.scores)

    def result(self) -> FrameBatch:
        n = self.n
        keys = np.concatenate(self.keys) if self.keys else np.zeros(0, KEY_DTYPE)
        scores = np.concatenate(self.scores) if self.scores else np.zeros(0, SCORE_DTYPE)
        return FrameBatch(self.start, self.chars[:n], self.colors[:n], self.cursor[:n],
                          self.ts[:n], self.action[:n], self.score[:n], self.part[:n], keys, scores,
                          None if self.bg is None else self.bg[:n],
                          None if self.native is None else self.native[:n], self.terminal)
