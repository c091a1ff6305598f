"""The compiled twins of the per-frame screen readers (window edges, native status rows) give what
the readers give, and language_fields' shortcuts (one read per distinct window) change nothing."""
import numpy as np
import pytest

from ldd_data.sources.nethack import kernels as k
from ldd_data.sources.nethack.screen import language_fields, message_line, overlay_text, window_edge

MARKERS = ("(end)", "--More--", "(1 of 2)", "(12 of 345)", "(end", "(a of 2)", "( of 2)", "(1 of )",
           "(1of 2)", "--More-", "-More--", "(end))", "(1 of 2", "x(end)")


def _py(kernel):
    return getattr(kernel, "py_func", kernel)


def _screens(rng, n, h=24, w=80):
    out = np.full((n, h, w), 32, np.uint8)
    for f in out:
        for _ in range(int(rng.integers(0, 4))):
            m = MARKERS[int(rng.integers(len(MARKERS)))].encode()
            r, c = int(rng.integers(0, h)), int(rng.integers(0, w))
            text = (m + (b"  x" if rng.random() < 0.2 else b""))[: w - c]
            f[r, c:c + len(text)] = np.frombuffer(text, np.uint8)
            if rng.random() < 0.3:  # text left of it, or a tab / form feed (blank to strip())
                f[r, int(rng.integers(0, c + 1))] = (120, 9, 12)[int(rng.integers(3))]
    return out


@pytest.mark.parametrize("h,w", [(24, 80), (30, 132), (25, 83)])
def test_window_edges_equal_window_edge(h, w):
    frames = _screens(np.random.default_rng(h * w), 600, h, w)
    frames[0] = 32
    frames[0, h - 1, 1:9] = np.frombuffer(b"--More--", np.uint8)  # a full-screen window: edge column 0
    want = [window_edge(f) for f in frames]
    idx = np.arange(len(frames))
    for kernel in (k.window_edges, _py(k.window_edges)):
        rows, cols = kernel(frames, idx)
        got = [None if r < 0 else (int(r), int(c)) for r, c in zip(rows, cols)]
        assert got == want
    assert sum(e is not None for e in want) > 100 and want[0] == (h - 1, 0)


def test_native_status_rows_equal_numpy():
    rng = np.random.default_rng(5)
    t, h, w = 300, 40, 100
    c = np.full((t, h, w), 32, np.uint8)
    for i in range(t):
        if i and rng.random() < 0.6:
            c[i] = c[i - 1]  # unchanged frames: rows not searched again
            continue
        for _ in range(int(rng.integers(0, 3))):
            r, col = int(rng.integers(0, h)), int(rng.integers(0, w - 2))
            c[i, r, col:col + 3] = np.frombuffer(b"HP:", np.uint8)
        if rng.random() < 0.2:
            c[i, int(rng.integers(1, h)), w - 2:] = np.frombuffer(b"HP", np.uint8)  # cut at the edge
    hp = ((c[:, 1:, :-2] == 72) & (c[:, 1:, 1:-1] == 80) & (c[:, 1:, 2:] == 58)).any(axis=2)
    want = np.where(hp.any(axis=1), h - 2 - np.argmax(hp[:, ::-1], axis=1), h - 2)
    assert (k.status_rows_of(c) == want).all()
    assert (_py(k._status_rows_kernel)(c, k.row_words(c)) == want).all()
    assert len(set(want.tolist())) > 10


def test_language_fields_reads_each_window_once_with_the_same_result():
    rng = np.random.default_rng(7)
    frames = _screens(rng, 200)
    frames[50] = 32
    for r, text in ((1, b"Weapons"), (2, b"a - a dagger"), (4, b"(end)")):
        frames[50, r, 30:30 + len(text)] = np.frombuffer(text, np.uint8)
    frames[50:80] = frames[50]  # one window shown for many frames
    frames[:, 0, :20] = np.frombuffer(b"Hello there--More-- ", np.uint8)
    frames[90:95, 0, 30:] = 32  # row 0 under a window starting at col 30
    out = language_fields(frames, arrays=True)
    lists = language_fields(frames)
    assert out["overlay"].to_pylist() == lists["overlay"] == [overlay_text(f) for f in frames]
    assert out["message"].to_pylist() == lists["message"] == [message_line(f) for f in frames]
    assert sum(o == "Weapons\na - a dagger" for o in lists["overlay"]) == 30
