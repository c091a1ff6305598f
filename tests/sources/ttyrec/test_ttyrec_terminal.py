"""Constructed byte streams: each case where NLE's converter is known wrong, and the conventions
(colours, cursor, keys, geometry). Every test runs on both engines."""
from __future__ import annotations

import numpy as np
import pytest

from _ttyrec_build import records_nle, records_v1, screen_text, write
from ldd_data.jit import HAVE_NUMBA
from ldd_data.sources.ttyrec import decode, scan_geometry

ENGINES = ["python"] + (["numba"] if HAVE_NUMBA else [])


@pytest.fixture(params=ENGINES)
def engine(request):
    return request.param


def dec(tmp_path, chunks, engine, nle=False, name="t.ttyrec", **kw):
    data = records_nle(chunks) if nle else records_v1(chunks)
    path = write(tmp_path / name, data, "bz2")
    batches = list(decode(path, engine=engine, batch_size=4096, **kw))
    assert len(batches) == 1
    return batches[0]


def test_last_record_is_kept(tmp_path, engine):
    b = dec(tmp_path, [b"\x1b[2J\x1b[HA", b"B", b"C"], engine)
    assert len(b) == 3
    assert [screen_text(c)[0] for c in b.tty_chars] == ["A", "AB", "ABC"]
    assert b.tty_cursor.tolist() == [[0, 1], [0, 2], [0, 3]]
    assert np.allclose(b.timestamp, [1_600_000_000, 1_600_000_001.001, 1_600_000_002.002])


def test_utf8_is_one_cell_per_character(tmp_path, engine):
    b = dec(tmp_path, ["\x1b[H│·─┌é★x".encode()], engine)
    assert b.tty_chars[0, 0, :7].tolist() == [ord("|"), ord("."), ord("-"), ord("-"), 0xE9,
                                               0x1A, ord("x")]
    assert b.tty_cursor[0].tolist() == [0, 7]


def test_unicode_glyph_table(tmp_path, engine):
    # NetHack 3.7's Enhanced symsets draw with CP437's Unicode images; engines' DEC images too.
    glyphs = "│─┌┐└┘┼┴┬┤├·■≡±░▒⌠≈◆♦⋅⎺⎽≤≥π"
    b = dec(tmp_path, [b"\x1b[H" + glyphs.encode()], engine)
    assert b.tty_chars[0, 0, :len(glyphs)].tobytes() == b"|--------||.|####{}}}.--<>#"


def test_utf8_character_split_across_records(tmp_path, engine):
    b = dec(tmp_path, [b"\x1b[Ha\xe2\x94", b"\x82b", b"\xe2", b"\x94\x80"], engine)
    rows = [screen_text(c)[0] for c in b.tty_chars]
    assert rows == ["a", "a|b", "a|b", "a|b-"]
    assert b.tty_cursor[:, 1].tolist() == [1, 3, 3, 4]


def test_escape_sequences_split_across_records(tmp_path, engine):
    b = dec(tmp_path, [b"\x1b[H\x1b[3", b"1mR\x1b", b"[0mN\x1b[", b"2;", b"5HX\x1b]0;ti", b"tle\x07Y"],
            engine)
    assert b.tty_chars[0, 0, 0] == 32 and b.tty_cursor[0].tolist() == [0, 0]
    assert b.tty_chars[1, 0, 0] == ord("R") and b.tty_colors[1, 0, 0] == 1
    assert screen_text(b.tty_chars[2])[0] == "RN" and b.tty_colors[2, 0, 1] == 7
    assert b.tty_cursor[3].tolist() == [0, 2]  # "ESC[2;" pending: nothing moved yet
    assert b.tty_chars[4, 1, 4] == ord("X")
    assert b.tty_chars[5, 1, 5] == ord("Y")  # the title string was skipped, not printed
    assert screen_text(b.tty_chars[5])[1] == "    XY"


def test_shift_out_survives_sgr_reset(tmp_path, engine):
    # A real 2012 recording does this: SO, then SGR 0 inside the line drawing. NLE's converter
    # drops DEC mode at the SGR reset and prints "lqk".
    b = dec(tmp_path, [b"\x1b)0\x1b[H\x0e\x1b[0mlqk\x1b[1;32mx\x0f\x1b[0mq"], engine)
    assert screen_text(b.tty_chars[0])[0] == "---|q"
    assert b.tty_colors[0, 0, :5].tolist() == [7, 7, 7, 10, 7]


def test_dec_graphics_table(tmp_path, engine):
    s = bytes(range(0x5F, 0x7F))
    b = dec(tmp_path, [b"\x1b(0" + s + b"\x1b(B" + s], engine)
    assert b.tty_chars[0, 0, :32].tobytes() == b"_}|bcdef#hi------p-r-||--|<>#|}."
    assert b.tty_chars[0, 0, 32:64].tobytes() == s


def test_dec_table_is_nles(tmp_path):
    # NLE's converter applies the same table to ESC ( 0 text (measured): ours must agree.
    pytest.importorskip("nle")
    from nle.dataset import Converter
    s = bytes(range(0x5F, 0x7F))
    path = write(tmp_path / "d.ttyrec.bz2", records_v1([b"\x1b(0" + s, b"x"]), "bz2")
    conv = Converter(24, 80, 1)
    conv.load_ttyrec(str(path))
    ch = np.zeros((2, 24, 80), np.uint8)
    args = (np.zeros((2, 24, 80), np.int8), np.zeros((2, 2), np.int16), np.zeros(2, np.int64),
            np.zeros(2, np.uint8), np.zeros(2, np.int32))
    conv.convert(ch, *args)
    (ours,) = decode(path)
    assert ours.tty_chars[0, 0, :32].tobytes() == ch[0, 0, :32].tobytes()


def test_scroll_region(tmp_path, engine):
    draw = b"".join(b"\x1b[%d;1HL%02d" % (r + 1, r) for r in range(24))
    b = dec(tmp_path, [draw, b"\x1b[3;6r\x1b[6;1H\n", b"\x1b[3;1H\x1bM", b"\x1b[r\x1b[24;1H\n"],
            engine)
    rows = [screen_text(c) for c in b.tty_chars]
    assert rows[1][1:8] == ["L01", "L03", "L04", "L05", "", "L06", "L07"]
    assert rows[1][23] == "L23"
    assert rows[2][1:8] == ["L01", "", "L03", "L04", "L05", "L06", "L07"]
    # ESC[r: the whole screen scrolls again (this file addresses 24 rows)
    assert rows[3][0] == "L01" and rows[3][22] == "L23" and rows[3][23] == ""


def test_cp437_ibmgraphics(tmp_path, engine):
    glyphs = bytes([0xDA, 0xC4, 0xBF, 0xB3, 0xFA, 0xFE, 0xF0, 0xF1, 0xB0, 0xB1, 0xF4, 0xF7, 0xC0,
                    0xD9, 0xC5, 0xC1, 0xC2, 0xB4, 0xC3, 0x82])
    b = dec(tmp_path, [b"\x1b[H" + glyphs], engine)
    assert b.tty_chars[0, 0, :20].tobytes() == b"---|.|####{}-----||\x82"
    assert scan_geometry(tmp_path / "t.ttyrec").encoding == "cp437"


def test_encoding_is_decided_per_file(tmp_path, engine):
    # C4 B3 (CP437 "─│") is also valid UTF-8 ("ĳ"); a later byte that is not UTF-8 makes the
    # whole file CP437, so the first record is read as box drawing too.
    b = dec(tmp_path, [b"\x1b[H\xc4\xb3", b"\xfa"], engine)
    assert b.tty_chars[0, 0, :2].tobytes() == b"-|"
    b = dec(tmp_path, [b"\x1b[H\xc4\xb3"], engine, name="u.ttyrec")
    assert b.tty_chars[0, 0, 0] == 0x1A  # read as UTF-8: one character, not representable


def test_wide_recording_is_emulated_wide_and_cropped(tmp_path, engine):
    # v1: the file writes to column 100, so the player's terminal was at least that wide; text
    # from column 70 does not wrap at 80.
    b = dec(tmp_path, [b"\x1b[1;100Hx", b"\x1b[2;70Habcdefghijklmnopqrst"], engine)
    geo = scan_geometry(tmp_path / "t.ttyrec")
    assert (geo.cols, geo.rows) == (100, 24)
    rows = screen_text(b.tty_chars[1])
    assert rows[0] == "" and rows[1] == " " * 69 + "abcdefghijk" and rows[2] == ""
    assert b.tty_cursor.tolist() == [[0, 80], [1, 80]]


def test_text_extent_counts_for_v1_only(tmp_path, engine):
    line = b"\r\n" + b"y" * 120
    b = dec(tmp_path, [line], engine)
    assert scan_geometry(tmp_path / "t.ttyrec").cols == 120
    assert screen_text(b.tty_chars[0])[1:3] == ["y" * 80, ""]
    # NLE's recorder writes to an 80x24 terminal that wraps
    b = dec(tmp_path, [line], engine, nle=True, name="n.ttyrec2")
    assert scan_geometry(tmp_path / "n.ttyrec2").cols == 80
    assert screen_text(b.tty_chars[0])[1:4] == ["y" * 80, "y" * 40, ""]
    assert b.tty_cursor[0].tolist() == [2, 40]


def test_24_row_recording_scrolls_at_row_24_and_taller_one_does_not(tmp_path, engine):
    b = dec(tmp_path, [b"\x1b[24;1HX\n"], engine)
    assert screen_text(b.tty_chars[0])[22:] == ["X", ""]
    assert b.tty_cursor[0].tolist() == [23, 1]  # LF keeps the column
    b = dec(tmp_path, [b"\x1b[24;1HX\n", b"\x1b[30;1HZ"], engine, name="tall.ttyrec")
    assert screen_text(b.tty_chars[0])[22:] == ["", "X"]
    assert b.tty_cursor.tolist() == [[24, 1], [24, 1]]  # below the crop: row 24


def test_colour_encoding(tmp_path, engine):
    s = (b"\x1b[H\x1b[31mA\x1b[1mB\x1b[0;91mC\x1b[0m D\x1b[7mE \x1b[0;1;7;34mF\x1b[0m"
         b"\x1b[38;5;2mG\x1b[38;5;196mH\x1b[38;2;255;255;0mI\x1b[0m\x1b[1m K\x1b[0m\x1b[30mL")
    b = dec(tmp_path, [s], engine, background=True)
    assert screen_text(b.tty_chars[0])[0] == "ABC DE FGHI KL"
    assert b.tty_colors[0, 0, :14].tolist() == [1, 9, 9, 0, 7, 23, 16, 28, 2, 9, 11, 0, 7, 0]
    assert b.tty_background[0, 0, :14].tolist() == [-1] * 14


def test_background_and_erase(tmp_path, engine):
    b = dec(tmp_path, [b"\x1b[2;1HAB\x1b[41;33m C\x1b[K\x1b[0m\x1b[3;1H\x1b[44mxy",
                       b"\x1b[0m\x1b[2J"], engine, background=True)
    assert b.tty_colors[0, 1, :5].tolist() == [7, 7, 3, 3, 0]  # a coloured blank keeps its colour
    assert b.tty_background[0, 1, :6].tolist() == [-1, -1, 1, 1, 1, 1]  # erase takes the bg
    assert b.tty_background[0, 1, 79] == 1
    assert b.tty_background[0, 2, :3].tolist() == [4, 4, -1]
    assert not b.tty_colors[1].any() and np.all(b.tty_background[1] == -1)
    (c,) = decode(tmp_path / "t.ttyrec", engine=engine)
    assert c.tty_background is None


def test_nle_sgr_mode(tmp_path, engine):
    b = dec(tmp_path, [b"\x1b[31;38;5;2mX\x1b[0;38;5;7;7mY\x1b[0;91mZ\x1b[0;1;33mW"], engine,
            sgr="nle")
    assert b.tty_colors[0, 0, :4].tolist() == [1, 7, 7, 11]
    b = dec(tmp_path, [b"\x1b[31;38;5;2mX\x1b[0;38;5;7;7mY\x1b[0;91mZ\x1b[0;1;33mW"], engine)
    assert b.tty_colors[0, 0, :4].tolist() == [2, 23, 9, 11]


def test_cursor_pending_wrap_and_autowrap(tmp_path, engine):
    b = dec(tmp_path, [b"\x1b[H" + b"a" * 80, b"b", b"\x1b[?7l\x1b[3;79Hxyz"], engine,
            nle=True)
    # waiting to wrap after the last column: one past it; without autowrap the cursor stays on
    # the last column and each further character overwrites it
    assert b.tty_cursor.tolist() == [[0, 80], [1, 1], [2, 79]]
    rows = screen_text(b.tty_chars[2])
    assert rows[1] == "b" and rows[2] == " " * 78 + "xz"


def test_alternate_screen(tmp_path, engine):
    b = dec(tmp_path, [b"\x1b[2;3Hmain", b"\x1b[?1049h\x1b[Halt", b"\x1b[?1049l"], engine)
    assert screen_text(b.tty_chars[0])[1] == "  main"
    assert screen_text(b.tty_chars[1])[:2] == ["alt", ""]
    assert screen_text(b.tty_chars[2])[1] == "  main" and b.tty_cursor[2].tolist() == [1, 6]


def test_editing_sequences(tmp_path, engine):
    b = dec(tmp_path, [b"\x1b[Habcdef\x1b[1;3H\x1b[2P", b"\x1b[1;2H\x1b[3@", b"\x1b[1;2H\x1b[2X",
                       b"\x1b[2;1Hq\x1b[4b", b"\x1b[3;1H\tT\x1b[2ZU", b"\x1b[4h\x1b[1;1HI\x1b[4l"],
            engine)
    rows = [screen_text(c) for c in b.tty_chars]
    assert rows[0][0] == "abef"
    assert rows[1][0] == "a   bef"
    assert rows[2][0] == "a   bef"
    assert rows[3][1] == "qqqqq"
    assert rows[4][2] == "U       T"
    assert rows[5][0] == "Ia   bef"


def test_keys_belong_to_the_frame_on_screen(tmp_path, engine):
    items = [("key", 0x61), b"\x1b[HA", ("key", 0x62), ("key", 0x63), b"B", b"C", ("key", 0x64)]
    b = dec(tmp_path, items, engine, nle=True, name="k.ttyrec2")
    assert len(b) == 3
    assert b.keys["frame"].tolist() == [-1, 0, 0, 2]
    assert bytes(b.keys["key"].tolist()) == b"abcd"
    assert b.action.tolist() == [0x62, -1, 0x64]
    k = b.by_keypress()
    assert k["frame"].tolist() == [0, 0, 2] and k["action"].tolist() == [0x62, 0x63, 0x64]
    assert screen_text(k["tty_chars"][2])[0] == "ABC"
    assert np.allclose(k["timestamp"], [1_600_000_002.002, 1_600_000_003.003, 1_600_000_006.006])


def test_scores_v3(tmp_path, engine):
    items = [b"A", ("score", 5), ("key", 1), ("score", 7), ("key", 2), b"B", b"C", ("score", 9)]
    b = dec(tmp_path, items, engine, nle=True, name="s.ttyrec3")
    assert b.score.tolist() == [7, 7, 9]
    assert b.scores["score"].tolist() == [5, 7, 9] and b.scores["frame"].tolist() == [0, 0, 2]
    assert b.keys["score"].tolist() == [5, 7]
    assert b.by_keypress()["score"].tolist() == [5, 7]


def test_empty_records_make_no_frame(tmp_path, engine):
    b = dec(tmp_path, [b"A", b"", b"B"], engine)
    assert len(b) == 2 and screen_text(b.tty_chars[1])[0] == "AB"


def test_engines_agree_on_random_streams(tmp_path):
    if len(ENGINES) < 2:
        pytest.skip("numba is not installed: only the reference engine")
    rng = np.random.default_rng(7)
    pieces = [b"\x1b[%d;%dH", b"\x1b[%dm", b"\x1b[38;5;%dm", b"\x1b[K", b"\x1b[%dJ", b"\x1b[%dL",
              b"\x1b[%dM", b"\x1b[%dP", b"\x1b[%d@", b"\x1b[%dX", b"\x1b[%d;%dr", b"\x1bM", b"\x1bD",
              b"\x1b7", b"\x1b8", b"\x1b(0", b"\x1b(B", b"\x1b)0", b"\x0e", b"\x0f", b"\r", b"\n",
              b"\x08", b"\t", b"\x1b[?7l", b"\x1b[?7h", b"\x1b[?1049h", b"\x1b[?1049l", b"\x1b[4h",
              b"\x1b[4l", b"\x1b[%db", b"\x1b]0;x\x07", b"\x1b[?6h", b"\x1b[?6l", b"\x1bc",
              "│·é★".encode(), b"\xe2\x94", b"\x80", b"\x1b", b"\x1b[", b"\x1b[1;", b"\x1b[?", b"\x7f",
              b"\x1b[!p", b"\x1b[2 q", b"\x1b#8", b"\x1b[s", b"\x1b[u", b"\x1b[%dd", b"\x1b[%dG"]
    texts = [b"abc", b"lqkx", b"hello world " * 3, b" ", b"0123456789" * 9]
    for trial in range(4):
        recs = []
        for _ in range(300):
            parts = []
            for _ in range(int(rng.integers(1, 8))):
                if rng.random() < 0.4:
                    parts.append(texts[int(rng.integers(len(texts)))])
                else:
                    p = pieces[int(rng.integers(len(pieces)))]
                    k = p.count(b"%d")
                    parts.append(p % tuple(int(v) for v in rng.integers(0, 40, k)) if k else p)
            recs.append(b"".join(parts))
        blob = b"".join(recs)
        cuts = np.sort(rng.choice(len(blob), 250, replace=False))
        chunks = [blob[a:b] for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(blob)])]
        for nle in (False, True):
            data = records_nle(chunks) if nle else records_v1(chunks)
            path = write(tmp_path / f"f{trial}{nle}.ttyrec", data, "none")
            assert (scan_geometry(path, compiled=True) == scan_geometry(path, compiled=False))
            a = list(decode(path, engine="python", batch_size=64, background=True))
            c = list(decode(path, engine="numba", batch_size=64, background=True))
            for x, y in zip(a, c, strict=True):
                for name, arr in x.arrays().items():
                    assert np.array_equal(arr, y.arrays()[name]), (trial, nle, name, x.start)


def test_agrees_with_pyte_on_plain_screens(tmp_path, engine):
    # pyte (test-only oracle) on the sequences both implement the same way.
    pyte = pytest.importorskip("pyte")
    stream_bytes = (b"\x1b[2J\x1b[Hhello\x1b[5;10Hworld\x1b[K\x1b[3;1H\x1b[1;31mred\x1b[0m"
                    b"\x1b[10;1Habcdefgh\x1b[10;3H\x1b[2P\x1b[10;2H\x1b[2@\x1b[12;1Hx\ty\tz"
                    b"\x1b[5;1H\x1b[2L\x1b[1;1H\x1b[1M\x1b[20;70H" + b"w" * 20 + b"\x1b[24;1H\n\n")
    b = dec(tmp_path, [stream_bytes], engine, nle=True)  # 80x24, as pyte
    screen = pyte.Screen(80, 24)
    stream = pyte.ByteStream(screen)
    stream.feed(stream_bytes)
    theirs = [line.rstrip() for line in screen.display]
    assert screen_text(b.tty_chars[0]) == theirs
    assert b.tty_cursor[0].tolist() == [screen.cursor.y, screen.cursor.x]


@pytest.mark.skipif(not HAVE_NUMBA, reason="Numba is not installed: every part runs as Python")
def test_compiled_parts_are_found_where_their_users_import_them():
    """With Numba, the container's record parser and both engines are the compiled ones: a kernel
    moved out of the module its user imports would silently fall back to Python."""
    from ldd_data.sources.ttyrec import container
    from ldd_data.sources.ttyrec.engines import NumbaEngine, engine_class
    from ldd_data.sources.ttyrec.geometry import _Scanner
    assert container._parser() is not container._parse_py
    assert engine_class("auto") is NumbaEngine
    assert _Scanner(extent=True, compiled=True).k.__name__.endswith("_scan_kernel")
