"""NLE's own ttyrec converter (``nle.dataset.Converter``) as a reference: the tests check our
decoder against it on the recordings where it is right, and the benchmarks time it."""
from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np


def nle_converter_batches(path: str | Path, version: int, rows: int = 24, cols: int = 80,
                          batch: int = 1024) -> Iterator[tuple[np.ndarray, ...]]:
    """(chars, colours, cursors, timestamps, keys, scores) of NLE's converter, ``batch`` frames at a
    time (the last batch shorter)."""
    from nle.dataset import Converter  # only when comparing: the decoder itself never needs it
    conv = Converter(rows, cols, version)
    conv.load_ttyrec(str(path))
    while True:
        bufs = (np.zeros((batch, rows, cols), np.uint8), np.zeros((batch, rows, cols), np.int8),
                np.zeros((batch, 2), np.int16), np.zeros(batch, np.int64), np.zeros(batch, np.uint8),
                np.zeros(batch, np.int32))
        remaining = conv.convert(*bufs)
        m = batch - remaining
        yield tuple(b[:m] for b in bufs)
        if remaining:
            return
