"""Language fields on the cases NLE's random games showed wrong or never reached: constructed
screens (each read per screen and by the batch reader, which must agree) and live NLE games
(the parsed fields against NLE's own ``message`` and ``blstats``)."""
import numpy as np
import pytest

from ldd_data.sources.nethack.screen import language_fields, message_line, overlay_text, status_lines
from ldd_data.sources.nethack.status import CONDITIONS, ENCUMBRANCE, HUNGER, parse_status
from tests.sources.test_nethack_screen import screen

TOP = (0, "Agent the Candidate            St:18/04 Dx:11 Co:9 In:9 Wi:13 Ch:11 Neutral S:0")


def both(frames: list[np.ndarray]) -> dict:
    """language_fields of the batch, checked against the per-screen readers."""
    out = language_fields(np.stack(frames))
    arrays = language_fields(np.stack(frames), arrays=True)
    for i, f in enumerate(frames):
        assert out["message"][i] == message_line(f)
        assert out["overlay"][i] == overlay_text(f)
        stats = parse_status(status_lines(f))
        assert {k: out[k][i] for k in stats} == stats
    assert all(arrays[k].to_pylist() == out[k] for k in out)
    return out


def bottom(rest: str, xp: str = "Xp:1/0", ac: int = 4, turn: str = " T:4") -> str:
    return f"Dlvl:1 $:0 HP:14(14) Pw:4(4) AC:{ac} {xp}{turn} {rest}".rstrip()


@pytest.mark.parametrize("word", HUNGER + ENCUMBRANCE)
def test_every_hunger_and_encumbrance_word(word):
    group = "hunger" if word in HUNGER else "encumbrance"
    lines = [bottom(word), bottom(f"{word} Blind"), "x " + bottom(word)]  # fast path; text before it
    out = both([screen({22: TOP, 23: (0, t)}) for t in lines] + [screen({23: (0, f"Home 1 HP:3(4) {word}")})])
    assert out[group] == [word] * 4


def test_starved_and_conditions_in_netHacks_order():
    line = bottom("Starved Overloaded Stone Slime Strngl FoodPois TermIll Blind Deaf Stun Conf Hallu "
                  "Lev Fly Ride")
    assert len(line) <= 200
    frames = [screen({22: TOP, 23: (0, line[:80])}), screen({23: (0, "Dlvl:2 HP:1(9) Conf Blind Weak")})]
    frames += [screen({22: TOP, 23: (0, bottom("Hungry Hallu Stun"))}),
               screen({22: TOP, 23: (0, bottom(""))})]
    out = both(frames)
    assert out["hunger"] == ["Starved", "Weak", "Hungry", None]
    assert out["encumbrance"][0] == "Overloaded"
    shown = line[:80].split()[9:]
    assert out["condition"][0] == " ".join(c for c in CONDITIONS if c in shown)
    assert out["condition"][1:] == ["Blind Conf", "Stun Hallu", None]


def test_stats_the_random_games_never_reached():
    lines = {
        "xp 14": bottom("", xp="Xp:14/21345"),
        "negative ac": bottom("Burdened", ac=-12),
        "polymorphed": bottom("Stressed", xp="HD:5"),
        "no time": bottom("Strained", turn=""),
        "no showexp": bottom("Overtaxed", xp="Xp:7"),
        "3.4.3": "Dlvl:3 $:0 HP:14(14) Pw:4(4) AC:4 Exp:9 T:40 Satiated",
    }
    out = both([screen({22: TOP, 23: (0, t)}) for t in lines.values()])
    got = {k: (out["xp_level"][i], out["ac"][i], out["turn"][i], out["encumbrance"][i], out["hunger"][i])
           for i, k in enumerate(lines)}
    assert got == {"xp 14": (14, 4, 4, None, None), "negative ac": (1, -12, 4, "Burdened", None),
                   "polymorphed": (5, 4, 4, "Stressed", None), "no time": (1, 4, None, "Strained", None),
                   "no showexp": (7, 4, 4, "Overtaxed", None), "3.4.3": (9, 4, 40, None, "Satiated")}


def test_status_highlights_colour_the_line_but_keep_its_text():
    """statushilites wrap fields in colour codes (and inverse video); decoded, the line parses the same."""
    from ldd_data.sources.ttyrec import Geometry, decode_records
    hl = (b"\x1b[2J\x1b[24;1HDlvl:1 $:0 HP:\x1b[1;31m3\x1b[0m(\x1b[32m14\x1b[0m) Pw:4(4) "
          b"AC:\x1b[7m-1\x1b[27m Xp:1/0 T:9 \x1b[33;1mHungry\x1b[m \x1b[35mConf\x1b[0m")
    (b,) = decode_records([(Geometry(80, 24, "cp437"), [(1, 0, 0, hl)])])
    out = both([b.tty_chars[0]])
    got = (out["hp"], out["hp_max"], out["ac"], out["hunger"], out["condition"])
    assert got == ([3], [14], [-1], ["Hungry"], ["Conf"])
    assert len(set(b.tty_colors[0, 23].tolist())) > 2  # the colours are there


def test_full_screen_windows_give_no_message_and_keep_column_0():
    disco = screen({0: (0, "Discoveries"), 2: (0, "Armor"), 3: (1, "gauntlets of power (brown gloves)"),
                    5: (1, "--More--")})
    version = screen({0: (0, "* partisan (vulgar polearm)"), 1: (0, "* ranseur (guisarme)"), 3: (0, "(end)")})
    pages = screen({0: (0, "Weapons"), 1: (0, "a - a +2 long sword"), 23: (0, "(1 of 2)")})
    out = both([disco, version, pages])
    assert out["message"] == ["", "", ""]
    assert out["overlay"][0] == "Discoveries\n\nArmor\n gauntlets of power (brown gloves)"
    assert out["overlay"][1].startswith("* partisan") and out["overlay"][2].startswith("Weapons")


def test_message_stops_where_a_menu_over_a_stale_message_starts():
    stale = screen({0: (0, "Hello Agent, welcome to NetHack!  You are a neutral male human Monk.")})
    stale[0, 28:] = 32
    menu = "Weapons"
    stale[0, 28:28 + len(menu)] = np.frombuffer(menu.encode(), np.uint8)
    for r, t in ((1, "a - a +2 pair of leather gloves"), (2, "(end)")):
        stale[r, 28:28 + len(t)] = np.frombuffer(t.encode(), np.uint8)
    out = both([stale])
    assert out["message"] == ["Hello Agent, welcome to NetH"]
    assert out["overlay"] == ["Weapons\na - a +2 pair of leather gloves"]


def test_a_message_may_begin_with_blanks():
    farlook = screen({0: (9, "can be many things (unexplored)"), 22: TOP, 23: (0, bottom(""))})
    prompt = screen({0: (2, "   dark part of a room--More--  ")})
    out = both([farlook, prompt, screen({0: (5, "--More--")})])
    assert out["message"] == ["can be many things (unexplored)", "dark part of a room", ""]
    assert out["overlay"] == [None, None, None]


def test_language_agrees_with_nles_own_message_and_blstats():
    """A random NLE game: our message is NLE's message observation wherever one is shown and no
    window covers the map, and hunger, encumbrance and conditions are NLE's blstats."""
    import gymnasium as gym
    import nle  # noqa: F401
    env = gym.make("NetHackScore-v0", character="mon-hum-neu-mal",  # Challenge refuses seeds
                   observation_keys=("tty_chars", "blstats", "message"))
    rng = np.random.default_rng(0)
    games = iter(range(1, 1000))
    env.unwrapped.seed(next(games), 0, reseed=False)  # the same games on every run
    obs, _ = env.reset()
    frames, msgs, bl = [], [], []
    for _ in range(2500):
        frames.append(obs["tty_chars"].copy())
        msgs.append(bytes(obs["message"]).rstrip(b"\0").decode("latin-1"))
        bl.append(obs["blstats"].copy())
        obs, _, term, trunc, _ = env.step(int(rng.integers(env.action_space.n)))
        if term or trunc:
            env.unwrapped.seed(next(games), 0, reseed=False)
            obs, _ = env.reset()
    env.close()
    out = language_fields(np.stack(frames))
    compared = 0
    for i, m in enumerate(msgs):
        if not m.strip() or out["overlay"][i] is not None:
            continue
        compared += 1
        ours = out["message"][i]
        # NLE's message also holds what was typed at a prompt past the screen's edge, a count the
        # screen does not show, and the answer to a [yn] prompt the screen has not echoed yet:
        # there ours is its start
        rest = m.strip()[len(ours):]
        answered = ours.endswith(("]", ")")) and len(rest.strip()) == 1
        # row 0 reaches the screen's edge: the terminal leaves its last column to the cursor
        full = (frames[i][0, 78:] != 32).any()
        explained = not rest or rest.strip().isdigit() or full or answered
        assert m.strip().startswith(ours) and explained, (ours, m)
    assert compared > 1000
    hunger = {0: "Satiated", 1: None, 2: "Hungry", 3: "Weak", 4: "Fainting", 5: "Fainted", 6: "Starved"}
    for i, b in enumerate(bl):
        if out["hp"][i] is None:
            continue
        assert out["hunger"][i] == hunger[int(b[21])]
        assert out["encumbrance"][i] == (ENCUMBRANCE[int(b[22]) - 1] if b[22] else None)
        want = " ".join(c for k, c in enumerate(CONDITIONS) if int(b[25]) >> k & 1) or None
        assert out["condition"][i] == want
