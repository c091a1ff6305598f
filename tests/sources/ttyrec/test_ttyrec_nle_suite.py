"""The expected screens that ship with nle (nle/tests/test_converter.py), decoded by our decoder.

How the expected files relate to frames (read off nle's test_converter.py):
* ``*.frame.N.txt``, v1 files: NLE's frame N-1 = the screen after record N-1 (one frame per
  record; the files have no empty records, so it is our frame N-1 too).
* ``nle.*.frame.N.txt`` (v2/v3): NLE writes a frame per keypress, the screen when the key was
  pressed: it is our ``by_keypress()`` row N-1.
* ``rowscols.txt``: one "col row" line per NLE frame (NLE drops the last record: 2431 of 2432);
  NLE reports col 80 for a cursor beyond the 80-column crop.
* ``finalframe*.txt``: NLE's last frame (index 2430); colours as comma-separated NLE codes.
* ``timestamps.txt.bz2``: seconds per frame. ``actions.txt``: the first 150 keypresses.
  ``actions.scores.txt``: 69 keys (+ one unfilled 0) and all 70 score records.
"""
from __future__ import annotations

import bz2

import numpy as np
import pytest

from _ttyrec_build import frames, nle_tests_dir, screen_text
from ldd_data.sources.ttyrec import decode, iter_records
from ldd_data.sources.ttyrec.reference import nle_converter_batches

V1_FRAME_10 = ["2009-02-05.10_33_51", "2012-02-16.21_09_51", "2017-07-28.18_44_17",
               "2019-11-18.08_52_15"]


def _one(path, **kw):
    (b,) = frames(path, batch_size=100_000, **kw)
    return b


def _expected(path) -> list[str]:
    return [line.rstrip() for line in path.read_text(encoding="utf-8").splitlines()]


def _match(chars, path) -> bool:
    """The expected file's rows (NLE's test compares as many rows as the file has)."""
    exp = _expected(path)
    assert 23 <= len(exp) <= 24
    assert screen_text(chars)[:len(exp)] == exp
    return True


@pytest.mark.parametrize("stem", V1_FRAME_10)
def test_v1_frame_10(stem):
    d = nle_tests_dir()
    path = d / f"{stem}.ttyrec.bz2"
    assert all(len(r.data) > 0 for r in iter_records(path)), "frame index = record index"
    b = _one(path)
    assert _match(b.tty_chars[9], d / f"{stem}.frame.10.txt")


def test_2020_rowscols_timestamps_finalframe():
    d = nle_tests_dir()
    stem = "2020-10-03.17_27_10"
    b = _one(d / f"{stem}.ttyrec.bz2")
    colrows = [tuple(int(i) for i in line.split()) for line in
               (d / f"{stem}.rowscols.txt").read_text().splitlines()]
    with bz2.open(d / f"{stem}.timestamps.txt.bz2") as f:
        stamps = [float(line) for line in f]
    assert len(colrows) == 2431 and len(stamps) == 2432
    assert len(b) == 2432  # NLE drops the last record; we keep it
    got = [(int(c), int(r)) for r, c in b.tty_cursor[:2431]]
    assert got == colrows
    assert np.allclose(b.timestamp, stamps, rtol=0, atol=1e-6)
    assert screen_text(b.tty_chars[2430]) == _expected(d / f"{stem}.finalframe.txt")


def _final_colors(d, stem):
    return np.array([[int(c) for c in line.split(",")] for line in
                     (d / f"{stem}.finalframe.colors.txt").read_text().splitlines()])


def test_2020_final_colours_nle_mode_exact():
    d = nle_tests_dir()
    stem = "2020-10-03.17_27_10"
    b = _one(d / f"{stem}.ttyrec.bz2", sgr="nle")
    assert np.array_equal(b.tty_colors[2430].astype(int), _final_colors(d, stem))


def test_2020_final_colours_xterm_mode_differs_only_where_nle_drops_256_colours():
    # This recording colours with ESC[38;5;Nm, which NLE's converter ignores (it stops reading
    # the sequence at 38). A real terminal shows those colours; our default mode does too. Every
    # cell that differs is one NLE shows in the default foreground (7, or 23 reversed) and we show
    # in the colour the recording asked for.
    d = nle_tests_dir()
    stem = "2020-10-03.17_27_10"
    b = _one(d / f"{stem}.ttyrec.bz2")
    exp = _final_colors(d, stem)
    got = b.tty_colors[2430].astype(int)
    diff = got != exp
    assert diff.sum() == 231
    assert set(exp[diff].tolist()) <= {7, 23}
    assert np.all((got[diff] >= 16) == (exp[diff] >= 16))  # reverse video agrees
    assert set((got[diff] % 16).tolist()) == {1, 2, 3, 4, 8, 10, 11, 12, 15}
    chars = b.tty_chars[2430]
    assert np.all(chars[diff] != ord(" "))


def test_2018_frame_count():
    d = nle_tests_dir()
    b = _one(d / "2018-09-27.00_20_39.ttyrec.bz2")
    assert len(b) == 335  # nle: 500 - 165 remaining


def test_v2_frame_150_and_actions():
    d = nle_tests_dir()
    b = _one(d / "nle.2734875.0.ttyrec2.bz2")
    k = b.by_keypress()
    assert _match(k["tty_chars"][149], d / "nle.2734875.0.frame.150.txt")
    exp = [int(a) for a in (d / "nle.2734875.0.actions.txt").read_text().split()]
    assert len(exp) == 150
    assert k["action"][:150].tolist() == exp
    assert len(b.keys) == 164 and len(b) == 211
    # action[t] is the first key pressed on frame t
    first = {}
    for f, key in zip(b.keys["frame"].tolist(), b.keys["key"].tolist()):
        first.setdefault(f, key)
    assert {t: int(a) for t, a in enumerate(b.action) if a >= 0} == first


def test_v3_frame_44_actions_scores():
    d = nle_tests_dir()
    b = _one(d / "nle.2783801.0.ttyrec3.bz2")
    k = b.by_keypress()
    assert _match(k["tty_chars"][43], d / "nle.2783801.0.frame.44.txt")
    lines = (d / "nle.2783801.0.actions.scores.txt").read_text().splitlines()
    actions = [int(a) for a in lines[0].split()]
    scores = [int(s) for s in lines[1].split()]
    assert len(k["action"]) == 69 and actions[69] == 0  # NLE's 70th slot stays unfilled
    assert k["action"].tolist() == actions[:69]
    assert b.scores["score"].tolist() == scores  # every score record, in order
    assert k["score"].tolist() == scores[:69]  # the score logged before each key


@pytest.mark.parametrize("name,version", [("nle.2734875.0.ttyrec2.bz2", 2),
                                          ("nle.2783801.0.ttyrec3.bz2", 3)])
def test_nle_recordings_match_nle_converter_at_every_keypress(name, version):
    # NLE's own recordings are plain 80x24 ASCII, where NLE's converter is right: every frame
    # of its per-keypress view must match ours (chars, colours, cursor, time, key).
    d = nle_tests_dir()
    ch, co, cu, ts, ac, _ = next(nle_converter_batches(d / name, version, batch=4096))
    k = _one(d / name).by_keypress()
    m = len(ch)
    assert m >= 69
    assert np.array_equal(k["tty_chars"][:m], ch)
    assert np.array_equal(k["tty_colors"][:m], co)
    assert np.array_equal(k["tty_cursor"][:m].astype(np.int16), cu)
    assert np.array_equal(k["action"][:m].astype(np.uint8), ac)
    assert np.allclose(k["timestamp"][:m], ts / 1e6, rtol=0, atol=1e-6)


def test_decoding_in_small_batches_gives_the_same_frames():
    d = nle_tests_dir()
    path = d / "nle.2783801.0.ttyrec3.bz2"
    whole = _one(path)
    parts = list(decode(path, batch_size=7))
    assert [len(p) for p in parts[:-1]] == [7] * (len(parts) - 1)
    assert [p.start for p in parts] == list(range(0, len(whole), 7))
    for name in ("tty_chars", "tty_colors", "tty_cursor", "timestamp", "action", "score"):
        assert np.array_equal(np.concatenate([getattr(p, name) for p in parts]),
                              getattr(whole, name)), name
    assert np.array_equal(np.concatenate([p.keys for p in parts]), whole.keys)
    assert np.array_equal(np.concatenate([p.scores for p in parts]), whole.scores)
    for p in parts:  # each batch carries the events of its own frames
        assert np.all((p.keys["frame"] >= p.start) | (p.keys["frame"] < 0))
        assert np.all(p.keys["frame"] < p.start + len(p))
