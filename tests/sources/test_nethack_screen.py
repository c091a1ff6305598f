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
    assert parse_status(status_lines(c)) == {"dlvl": 3, "gold": 120, "hp": 9, "hp_max": 14, "pw": 4, "pw_max": 6,
                                             "ac": -2, "xp_level": 5, "turn": 4021, "hunger": "Hungry",
                                             "encumbrance": "Burdened"}
    assert overlay_text(c) is None


def test_status_variants():
    old = parse_status("x\nDlvl:1 $:0 HP:14(14) Pw:4(4) AC:4 Exp:1 Satiated Overloaded")
    assert (old["xp_level"], old["turn"], old["hunger"], old["encumbrance"]) == (1, None, "Satiated", "Overloaded")
    odd = parse_status("x\nHome 1 $:7 HP:3(10) Pw:0(0) AC:9 HD:2 T:55 Weak")  # general path
    assert (odd["dlvl"], odd["gold"], odd["hp"], odd["xp_level"], odd["turn"], odd["hunger"]) == (None, 7, 3, 2, 55, "Weak")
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
    from ldd_data.sources.nethack.screen import window_candidates
    markers = (b"(end)", b"--More--", b" of ")
    rng = np.random.default_rng(0)
    frames = np.stack([screen({r: (int(rng.integers(0, 60)), str(w))})
                       for r, w in zip(rng.integers(0, 24, 300),
                                       rng.choice(["(end)", "--More--", "(1 of 2)", "plain", "-More-", "(en d)"], 300))])
    # the kernel looks within rows: a marker split across two rows does not count
    want = [any(m in row.tobytes() for row in f[1:] for m in markers) for f in frames]
    assert window_candidates(frames).tolist() == want and 0 < sum(want) < 300


def test_language_fields_arrays_mode_matches_lists():
    frames = np.stack([screen({23: BOTTOM}), screen({}), screen({22: TOP, 23: BOTTOM})])
    lists, arrays = language_fields(frames), language_fields(frames, arrays=True)
    assert arrays["hp"].tolist() == lists["hp"] == [9, None, 9]
    assert arrays["message"] == lists["message"] and arrays["hunger"] == lists["hunger"] == ["Hungry", None, "Hungry"]
