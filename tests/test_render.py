"""`ldd-data render` and `show --png`: a known terminal screen puts the right colours at known pixels
(foreground, bright in the bold face, reverse video, the cursor), a grid game's cells take their
entities' colours and the legend its names, a GIF has one frame per step asked, and bad ranges or
names are one Error: line."""
from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image

import ldd_data
from ldd_data import Episode, FieldSpec, TrajectoryWriter
from ldd_data.cli import main
from ldd_data.render import caption_lines, layout, parse_steps, render
from ldd_data.render_grid import colour, entity_names
from ldd_data.render_terminal import PALETTE, cell_size

SCREEN = [FieldSpec("tty_chars", "uint8", (24, 80), "grid"),
          FieldSpec("tty_colors", "int8", (24, 80), "grid"),
          FieldSpec("tty_cursor", "uint8", (2,), "scalar"), FieldSpec("message", "string", (), "text"),
          FieldSpec("action", "int64", (), "action", "keypress byte, when logged")]
MESSENGER = ("Messenger grid [y, x, channel], uint8 ids: channel 0 entities (2 airplane, 3 mage, 4 dog; "
             "0 empty), channel 1 the agent without the message (15), channel 2 the agent with the message "
             "(16)")


def screen(n: int):
    chars = np.full((n, 24, 80), 32, np.uint8)
    colors = np.zeros((n, 24, 80), np.int8)
    for t in range(n):
        chars[t, 5, 10], colors[t, 5, 10] = ord("@"), 15          # bright white, bold
        chars[t, 6, 10], colors[t, 6, 10] = ord("#"), 1           # red
        chars[t, 7, 10], colors[t, 7, 10] = ord("X"), 2 + 16      # green, reverse video
        chars[t, 8, 10], colors[t, 8, 10] = ord("H"), 1           # red, regular face
        chars[t, 8, 12], colors[t, 8, 12] = ord("H"), 9           # bright red, bold face
        chars[t, 0, :5] = np.frombuffer(f"Hi {t}!".encode()[:5], np.uint8)
        colors[t, 0, :5] = 7
    cursor = np.array([[5, 10]] * n, np.uint8)
    return chars, colors, cursor


@pytest.fixture
def nethack(tmp_path):
    chars, colors, cursor = screen(4)
    with TrajectoryWriter(tmp_path / "nh", fields=SCREEN) as w:
        w.add_episode(Episode(steps={"tty_chars": chars, "tty_colors": colors, "tty_cursor": cursor,
                                     "message": ["Hello.", "", "You see a door.", None],
                                     "action": [44, 107, 4, 27], "action_source": "logged"},
                              source="s", split="train", task="find the stairs"))
    return ldd_data.open(tmp_path / "nh")


@pytest.fixture
def grid(tmp_path):
    g = np.zeros((2, 10, 10, 3), np.uint8)
    g[:, 1, 2, 0] = 3       # a mage
    g[:, 4, 4, 0] = 4       # a dog
    g[0, 4, 4, 1] = 15      # the agent on the dog's cell, then with the message
    g[1, 4, 4, 2] = 16
    with TrajectoryWriter(tmp_path / "grid", fields=[FieldSpec("symbols", "uint8", (10, 10, 3), "grid",
                                                               MESSENGER)]) as w:
        w.add_episode(Episode(steps={"symbols": g}, source="s", split="dev", manual="the mage is the goal"))
    return ldd_data.open(tmp_path / "grid")


def cell(img: np.ndarray, r: int, c: int) -> np.ndarray:
    w, h = cell_size(14)
    return img[r * h:(r + 1) * h, c * w:(c + 1) * w].reshape(-1, 3)


def test_screen_colours_at_known_cells(nethack, tmp_path):
    out = tmp_path / "s.png"
    r = render(nethack, 0, out, steps="2")
    assert r["frames"] == 1 and r["steps"] == [2, 3]
    img = np.asarray(Image.open(out).convert("RGB"))
    w, h = cell_size(14)
    assert img.shape[1] == 80 * w and img.shape[0] > 24 * h  # the caption below the screen
    colours = {tuple(p) for p in cell(img, 6, 10)}
    assert tuple(PALETTE[1]) in colours and (0, 0, 0) in colours  # red glyph on black
    assert not any(p[1] > 40 or p[2] > 40 for p in colours)      # nothing but shades of red
    rev = cell(img, 7, 10)
    assert tuple(rev[0]) == tuple(PALETTE[2])                      # reverse: the cell is green ...
    assert (rev == 0).all(axis=1).any()                            # ... with a black glyph
    assert {tuple(p) for p in cell(img, 3, 40)} == {(0, 0, 0)}     # a blank cell
    at = {tuple(p) for p in cell(img, 5, 10)}
    assert (255, 255, 255) in at and (255, 200, 0) in at           # bright white '@' inside the cursor box
    assert tuple(img[5 * h + h // 2, 10 * w]) == (255, 200, 0)     # the box's left edge
    # bright colours are drawn in the bold face: more ink than the regular 'H'
    ink = [int((cell(img, 8, c).max(axis=1) > 60).sum()) for c in (10, 12)]
    assert ink[1] > ink[0]
    assert tuple(PALETTE[9]) in {tuple(p) for p in cell(img, 8, 12)}


def test_gif_has_one_frame_per_step(nethack, tmp_path):
    out = tmp_path / "e.gif"
    r = render(nethack, 0, out, steps="1:4")
    with Image.open(out) as im:
        assert im.n_frames == 3 == r["frames"] and im.size == (r["width"], r["height"])
    res = CliRunner().invoke(main, ["render", str(nethack.root), "--episode", "0", "--steps", "0:", "--out",
                                    str(tmp_path / "all.gif")])
    assert res.exit_code == 0, res.output
    assert "4 frames (steps 0..3)" in res.output
    with Image.open(tmp_path / "all.gif") as im:
        assert im.n_frames == 4


def test_caption_and_key_names(nethack, tmp_path):
    lay = layout(nethack)
    assert lay.screen and lay.texts == ["message"]
    step = nethack.window(0, 0, 1)
    lines = caption_lines(nethack, nethack.episode_info(0), 0, step, lay, 100)
    assert lines[1:] == ["task: find the stairs", "message: Hello.", "action: 44 (',')"]
    res = CliRunner().invoke(main, ["show", str(nethack.root), "--episode", "0", "--step", "3", "--png",
                                    str(tmp_path / "one.png")])
    assert res.exit_code == 0, res.output
    assert "action: 27 (ESC) (source: logged)" in res.output and (tmp_path / "one.png").is_file()
    res = CliRunner().invoke(main, ["show", str(nethack.root), "--episode", "0", "--step", "2"])
    assert "action: 4 (^D)" in res.output


def test_grid_cells_and_legend(grid, tmp_path):
    names = entity_names(grid.fields[0])
    assert names == {2: "airplane", 3: "mage", 4: "dog", 0: "empty", 15: "the agent without the message",
                     16: "the agent with the message"}
    out = tmp_path / "g.png"
    render(grid, 0, out)
    img = np.asarray(Image.open(out).convert("RGB"))
    size = img.shape[1]
    cellpx = 40  # 400 pixels over 10 columns
    assert tuple(img[1 * cellpx + 3, 2 * cellpx + 3]) == colour(3)            # the mage's cell
    assert tuple(img[4 * cellpx + 3, 4 * cellpx + 3]) == colour(4)            # the dog under the agent
    assert tuple(img[4 * cellpx + cellpx // 2 - 10, 4 * cellpx + cellpx // 2 - 10]) == colour(15)  # inset
    assert tuple(img[0 * cellpx + 3, 0 * cellpx + 3]) == (242, 242, 242)      # empty
    assert size > 10 * cellpx                                                  # the legend on the right
    legend = img[:200, 10 * cellpx + 12:]
    found = {c for c in (3, 4, 15, 16) if (legend == colour(c)).all(axis=2).any()}
    assert found == {3, 4, 15}  # the ids of the steps drawn: 16 comes at step 1
    lines = caption_lines(grid, grid.episode_info(0), 0, grid.window(0, 0, 1), layout(grid), 80)
    assert lines[1] == "manual: the mage is the goal"


def test_bad_requests_are_one_line(nethack, tmp_path):
    assert parse_steps("2:", 4, 0) == range(2, 4) and parse_steps(None, 4, 0) == range(0, 1)
    for args, why in ((["--steps", "5:9", "--out", "x.gif"], "--steps 5:9: episode 0 has steps 0..3"),
                      (["--steps", "a:b", "--out", "x.gif"], "--steps 'a:b': use A:B, A: or A"),
                      (["--steps", "0:2", "--out", str(tmp_path / "x.png")], "a PNG holds one step"),
                      (["--out", str(tmp_path / "x.bmp")], "ends in .png, .gif or .mp4")):
        res = CliRunner().invoke(main, ["render", str(nethack.root), "--episode", "0", *args])
        assert res.exit_code == 1 and "Traceback" not in res.output, res.output
        assert res.output.startswith("Error: ") and why in res.output
    res = CliRunner().invoke(main, ["render", str(nethack.root), "--episode", "7", "--out", "x.png"])
    assert res.exit_code == 1 and "no episode 7" in res.output


def test_mp4_has_one_frame_per_step(nethack, tmp_path):
    pytest.importorskip("imageio_ffmpeg")  # the `video` extra
    import imageio.v2 as imageio
    r = render(nethack, 0, tmp_path / "e.mp4", steps="0:3", fps=2)
    reader = imageio.get_reader(tmp_path / "e.mp4")
    assert reader.count_frames() == 3 == r["frames"]
    w, h = reader.get_meta_data()["size"]
    assert (w, h) == (r["width"] + r["width"] % 2, r["height"] + r["height"] % 2)  # padded to even sides
