"""Language read off NetHack screens: message, status and its stats, menus over the map."""
import numpy as np

from ldd_data.sources.nethack.screen import (language_fields, message_line, overlay_text, parse_status,
                                             status_lines)


def screen(rows: dict[int, tuple[int, str]]) -> np.ndarray:
    c = np.full((24, 80), 32, np.uint8)
    for r, (col, text) in rows.items():
        b = text.encode("latin-1")
        c[r, col:col + len(b)] = np.frombuffer(b, np.uint8)
    return c


BOTTOM = (0, "Dlvl:3 $:120 HP:9(14) Pw:4(6) AC:-2 Xp:5/123 T:4021 Hungry Burdened")
TOP = (0, "Agent the Candidate            St:18/04 Dx:11 Co:9 In:9 Wi:13 Ch:11 Neutral S:0")


def test_message_strips_more_and_status_parses():
    c = screen({0: (0, "You hit the jackal.--More--"), 22: TOP, 23: BOTTOM, 5: (10, "|..@..|")})
    assert message_line(c) == "You hit the jackal."
    assert status_lines(c) == TOP[1] + "\n" + BOTTOM[1]
    assert parse_status(status_lines(c)) == {"dlvl": 3, "gold": 120, "hp": 9, "hp_max": 14, "pw": 4,
                                             "pw_max": 6, "ac": -2, "xp_level": 5, "turn": 4021,
                                             "hunger": "Hungry", "encumbrance": "Burdened",
                                             "condition": None}
    assert overlay_text(c) is None


def test_status_variants():
    old = parse_status("x\nDlvl:1 $:0 HP:14(14) Pw:4(4) AC:4 Exp:1 Satiated Overloaded")
    assert ((old["xp_level"], old["turn"], old["hunger"], old["encumbrance"])
            == (1, None, "Satiated", "Overloaded"))
    odd = parse_status("x\nHome 1 $:7 HP:3(10) Pw:0(0) AC:9 HD:2 T:55 Weak")  # general path
    assert ((odd["dlvl"], odd["gold"], odd["hp"], odd["xp_level"], odd["turn"], odd["hunger"])
            == (None, 7, 3, 2, 55, "Weak"))
    assert parse_status("") == dict.fromkeys(parse_status(""))


def test_menu_overlay_text():
    c = screen({0: (40, "Pick up what?"), 2: (40, "Weapons"), 3: (40, "a - a dagger"),
                4: (40, "b - 2 arrows"), 6: (40, "(end)"), 5: (0, "|....."), 23: BOTTOM})
    assert overlay_text(c) == "Pick up what?\n\nWeapons\na - a dagger\nb - 2 arrows"
    c2 = screen({0: (20, "Things that are here:"), 1: (20, "a scroll labeled FOO"), 2: (20, "--More--")})
    assert overlay_text(c2) == "Things that are here:\na scroll labeled FOO"
    c3 = screen({0: (0, "Discoveries"), 1: (0, "x"), 23: (0, "(1 of 2)")})
    assert overlay_text(c3) == "Discoveries\nx"
    c4 = screen({0: (0, "You see here a dagger.--More--")})  # row 0 is the message line
    assert overlay_text(c4) is None


def test_language_fields_batch_equals_per_frame():
    frames = [screen({0: (0, "Hello--More--"), 22: TOP, 23: BOTTOM}),
              screen({0: (40, "Pick up what?"), 3: (40, "(end)"), 23: BOTTOM}),
              screen({0: (0, "Hello--More--"), 22: TOP, 23: BOTTOM}),
              screen({})]
    out = language_fields(np.stack(frames))
    assert out["message"] == ["Hello", "", "Hello", ""]  # a window's top line is not a message
    assert out["overlay"] == [None, "Pick up what?", None, None]
    assert out["hp"] == [9, 9, 9, None] and out["turn"] == [4021, 4021, 4021, None]
    assert out["status"][3] == "" and out["status"][1] == "\n" + BOTTOM[1]


def test_window_candidates_kernel_matches_a_plain_search():
    from ldd_data.sources.nethack.kernels import window_candidates
    markers = (b"(end)", b"--More--", b" of ")
    rng = np.random.default_rng(0)
    frames = np.stack([screen({r: (int(rng.integers(0, 60)), str(w))})
                       for r, w in zip(rng.integers(0, 24, 300),
                                       rng.choice(["(end)", "--More--", "(1 of 2)", "plain", "-More-",
                                                   "(en d)"], 300))])
    # the kernel looks within rows: a marker split across two rows does not count
    want = [any(m in row.tobytes() for row in f[1:] for m in markers) for f in frames]
    assert window_candidates(frames).tolist() == want and 0 < sum(want) < 300


def test_language_fields_arrays_mode_matches_lists():
    frames = np.stack([screen({23: BOTTOM}), screen({}), screen({22: TOP, 23: BOTTOM})])
    lists, arrays = language_fields(frames), language_fields(frames, arrays=True)
    assert arrays["hp"].to_pylist() == lists["hp"] == [9, None, 9]
    assert arrays["message"].to_pylist() == lists["message"]  # text fields: Arrow arrays
    assert arrays["hunger"].to_pylist() == lists["hunger"] == ["Hungry", None, "Hungry"]


def _variants(rng, n):
    """Status lines around the usual bottom line: odd spacing, signs, missing parts, long numbers,
    extra words, non-ASCII, text before it."""
    words = ["Hungry", "Burdened", "Weak", "Satiated", "Overloaded", "Stressed", "Blind", "Hungryx",
             "Fainted"]
    out = []
    for _ in range(n):
        parts = [f"Dlvl:{rng.integers(-3, 60)}", "$:" + "7" * int(rng.integers(1, 22)),
                 f"HP:{rng.integers(-5, 300)}({rng.integers(0, 300)})",
                 f"Pw:{rng.integers(-5, 99)}({rng.integers(0, 99)})", f"AC:{rng.integers(-20, 11)}",
                 str(rng.choice(["Xp", "Exp", "HD"])) + f":{rng.integers(0, 30)}"]
        if rng.random() < 0.5:
            parts[-1] += str(rng.choice(["/1234", "/-5", "/", "/x"]))
        if rng.random() < 0.7:
            parts.append(str(rng.choice(["T:", "T:12", "T:" + "9" * int(rng.integers(1, 25)), "T:x"])))
        parts += list(rng.choice(words, int(rng.integers(0, 4))))
        sep = [str(rng.choice([" ", "  ", "", "\t"], p=[0.85, 0.1, 0.03, 0.02])) for _ in parts]
        line = "".join(p + s for p, s in zip(parts, sep))
        if rng.random() < 0.1:
            line = str(rng.choice(["x ", "Dlvl:1 $:0 ", "D", "Home 1 ", "é "])) + line
        if rng.random() < 0.05:
            line = line.replace("HP", "hp")
        out.append(line[:80])
    return out


def test_status_kernel_matches_parse_status():
    """The compiled parse of the usual bottom line gives what parse_status gives, and hands back
    (to parse_status) every line it does not read itself."""
    rng = np.random.default_rng(1)
    lines = _variants(rng, 3000)
    frames = np.stack([screen({22: TOP, 23: (0, t)}) for t in lines]
                      + [screen({23: (0, t)}) for t in lines[:200]] + [screen({22: TOP}), screen({})])
    out = language_fields(frames)
    for i, f in enumerate(frames):
        want = parse_status(status_lines(f))
        got = {k: out[k][i] for k in want}
        assert got == want, (status_lines(f), got, want)
        assert out["status"][i] == status_lines(f) and out["message"][i] == message_line(f)


def _py(kernel):
    return getattr(kernel, "py_func", kernel)  # the plain-Python body of a compiled kernel


def test_screen_kernels_compiled_equal_python():
    from ldd_data.sources.nethack import kernels as sc, status as st
    rng = np.random.default_rng(2)
    lines = _variants(rng, 60)
    frames = np.stack([screen({0: (0, "You see--More--"), 22: TOP, 23: (0, t), 5: (3, "(end)")})
                       for t in lines]
                      + [screen({0: (int(rng.integers(0, 5)), "é--More--  "), 7: (0, "(1 of 2)")}),
                         screen({})])
    frames[::7, 0, 79] = 0xA0  # a trailing non-breaking space: rstrip() removes it
    words = sc.row_words(frames)
    assert (sc._window_kernel(frames, words) == _py(sc._window_kernel)(frames, words)).all()
    w = sc.row_words(frames[:, 22:].reshape(len(frames), 1, -1)).reshape(len(frames), 1, -1)
    with np.errstate(over="ignore"):
        a, b = sc._distinct_kernel(w), _py(sc._distinct_kernel)(w)
    assert (a[0] == b[0]).all() and (a[1] == b[1]).all()
    blocks = frames[:, 22:]
    ta, tb = sc.status_texts(blocks, sc.SPACE), _py(sc.status_texts)(blocks, sc.SPACE)
    assert all((x == y).all() for x, y in zip(ta, tb))
    ma, mb = sc.message_texts(frames[:, 0], sc.SPACE), _py(sc.message_texts)(frames[:, 0], sc.SPACE)
    assert all((x == y).all() for x, y in zip(ma, mb))
    pa_, pb = st.parse_bottoms(blocks, ta[2]), _py(st.parse_bottoms)(blocks, ta[2])
    assert all((x == y).all() for x, y in zip(pa_, pb)) and pa_[5].sum() > 10


def test_distinct_blocks_match_numpy_unique():
    from ldd_data.sources.nethack.kernels import distinct as _distinct
    rng = np.random.default_rng(3)
    for shape in ((500, 80), (500, 2, 80), (300, 13), (1, 80)):
        a = rng.integers(0, 3, shape, dtype=np.uint8)
        a[1::3] = a[:-1:3]  # runs of repeats
        first, inv = _distinct(a)
        flat = a.reshape(len(a), -1)
        assert (flat[first][inv] == flat).all()  # each frame maps to a block equal to it
        assert len(first) == len(np.unique(flat, axis=0)) and (np.diff(first) > 0).all()


def test_window_markers_at_every_column():
    from ldd_data.sources.nethack.kernels import window_candidates
    frames, want = [], []
    for marker in ("(end)", "--More--", "(1 of 2)", " of ", "(en)", "--Mor--", " o f "):
        for col in range(80):
            f = screen({})
            text = marker[: 80 - col].encode()
            f[9, col:col + len(text)] = np.frombuffer(text, np.uint8)
            frames.append(f)
            want.append(any(m in f[9].tobytes() for m in (b"(end)", b"--More--", b" of ")))
    frames = np.stack(frames)
    assert window_candidates(frames).tolist() == want and sum(want) > 100
