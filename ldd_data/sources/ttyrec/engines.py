"""The two engines that apply records to a screen and snapshot frames: the same semantics.

``PythonEngine`` runs the reference :class:`~.terminal.Terminal`; ``NumbaEngine`` the compiled
state machine of ``_kernel`` (one call per block of records). ``engine_class`` picks one:
"auto" is Numba when it is installed (``ldd_data.jit.HAVE_NUMBA``).
"""
from __future__ import annotations

import numpy as np

from ...jit import HAVE_NUMBA
from .geometry import Geometry
from .terminal import Terminal

__all__ = ["ENGINES", "NumbaEngine", "PythonEngine", "engine_class"]

class PythonEngine:
    """The reference engine: the pure-Python Terminal."""

    name = "python"

    def __init__(self, geo: Geometry, sgr: str):
        self.term = Terminal(geo.cols, geo.rows, geo.encoding, sgr)

    def resize(self, geo: Geometry) -> None:
        self.term.resize(geo.cols, geo.rows)
        self.term.utf8 = geo.encoding == "utf-8"

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) of the terminal emulated now."""
        return self.term.chars.shape

    def run(self, buf: bytes, starts, ends, chars, colors, bg, cursor, k0: int, native=None) -> None:
        """``native`` [B, H, W] (or None): also the characters of the whole screen."""
        term = self.term
        feed = term.feed
        for j, (a, b) in enumerate(zip(starts.tolist(), ends.tolist())):
            feed(buf[a:b])
            k = k0 + j
            if native is not None:
                native[k] = term.chars
            r, c = chars.shape[1:]
            h, w = min(r, term.chars.shape[0]), min(c, term.chars.shape[1])
            if (h, w) != (r, c):  # a frame larger than this screen: blank padding, default colours
                chars[k], colors[k] = 32, 0
                if bg is not None:
                    bg[k] = -1
            chars[k, :h, :w] = term.chars[:h, :w]
            colors[k, :h, :w] = term.colors[:h, :w]
            if bg is not None:
                bg[k, :h, :w] = term.background[:h, :w]
            x = term.x + 1 if term.wrap_pending else term.x  # Terminal.cursor, on this frame's size
            cursor[k] = min(term.y, r), min(x, c)


class NumbaEngine:
    """The compiled engine (``_kernel``): same semantics, one call per block of records."""

    name = "numba"

    def __init__(self, geo: Geometry, sgr: str):
        from . import _kernel  # needs Numba: imported only when this engine is used
        self.k = _kernel
        self.scr, self.st = _kernel.new_state(geo.cols, geo.rows, geo.encoding == "utf-8",
                                              sgr == "nle")
        self._no_bg = np.empty((0, 1, 1), np.uint8)
        self._no_native = np.empty((0, 1, 1), np.uint8)

    def resize(self, geo: Geometry) -> None:
        k = self.k
        H, W = self.scr.shape[2], self.scr.shape[3]
        if (geo.cols, geo.rows) != (W, H):
            self.scr, self.st = k.resized(self.scr, self.st, geo.cols, geo.rows)
        self.st[k.UTF8] = 1 if geo.encoding == "utf-8" else 0

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) of the terminal emulated now."""
        return self.scr.shape[2], self.scr.shape[3]

    def run(self, buf: bytes, starts, ends, chars, colors, bg, cursor, k0: int, native=None) -> None:
        k = self.k
        want_bg = bg is not None
        k.run(self.scr, self.st, np.frombuffer(buf, np.uint8), starts, ends, k.TABLES, chars,
              colors.view(np.uint8), bg.view(np.uint8) if want_bg else self._no_bg, cursor, k0,
              want_bg, self._no_native if native is None else native)


ENGINES = ("auto", "numba", "python")


def engine_class(engine: str) -> type:
    if engine not in ENGINES:
        raise ValueError(f"engine {engine!r}: choose one of {ENGINES}")
    if engine == "python" or (engine == "auto" and not HAVE_NUMBA):
        return PythonEngine
    return NumbaEngine
