"""Helpers for the ttyrec tests: build record streams and files, find nle's shipped recordings."""
from __future__ import annotations

import bz2
import gzip
import importlib.util
import lzma
import struct
from pathlib import Path

import numpy as np
import pytest


def nle_tests_dir() -> Path:
    """nle's test folder (real public-server recordings with expected screens), or skip."""
    spec = importlib.util.find_spec("nle")
    if spec is None or not spec.submodule_search_locations:
        pytest.skip("nle is not installed: its shipped recordings are the expected-screen suite")
    d = Path(next(iter(spec.submodule_search_locations))) / "tests"
    if not (d / "2020-10-03.17_27_10.ttyrec.bz2").exists():
        pytest.skip(f"nle's test recordings are not in {d} (this nle build does not ship them)")
    return d


def records_v1(chunks, t0: int = 1_600_000_000) -> bytes:
    """v1 stream: one record per chunk (bytes), at t0 + i seconds + (i * 1000 % 1e6) us."""
    out = bytearray()
    for i, c in enumerate(chunks):
        out += struct.pack("<iii", t0 + i, i * 1000 % 1_000_000, len(c)) + c
    return bytes(out)


def records_nle(items, t0: int = 1_600_000_000) -> bytes:
    """v2/v3 stream: items are bytes (terminal output, channel 0), ("key", int) (channel 1) or
    ("score", int) (channel 2)."""
    out = bytearray()
    for i, it in enumerate(items):
        if isinstance(it, (bytes, bytearray)):
            ch, data = 0, bytes(it)
        elif it[0] == "key":
            ch, data = 1, bytes([it[1]])
        else:
            ch, data = 2, struct.pack("<i", it[1])
        out += struct.pack("<iiiB", t0 + i, i * 1000 % 1_000_000, len(data), ch) + data
    return bytes(out)


def write(path: Path, data: bytes, compression: str = "none") -> Path:
    if compression == "bz2":
        data = bz2.compress(data)
    elif compression == "gzip":
        data = gzip.compress(data)
    elif compression == "xz":
        data = lzma.compress(data)
    path.write_bytes(data)
    return path


def frames(path_or_paths, **kw):
    """All frames of a game in one FrameBatch-like dict of arrays, plus the batches."""
    from ldd_data.sources.ttyrec import decode
    batches = list(decode(path_or_paths, **kw))
    return batches


def screen_text(chars: np.ndarray) -> list[str]:
    return [row.tobytes().decode("latin-1").rstrip() for row in chars]
