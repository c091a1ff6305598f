"""Terminal screens (``tty_chars``, ``tty_colors``, ``tty_cursor``) drawn as a terminal draws them.

Colours are NLE's encoding, as our ttyrec decoder and NLE store them (``ldd_data.sources.ttyrec.
decoder``): 0-7 the ANSI colours, 8-15 the same made bright (bold, SGR 90-97, or a 256-colour code
the decoder mapped to its nearest of the 16: the format keeps no index above 15), and +16 reverse
video. A terminal draws a bright colour in the bold face, so cells 8-15 use DejaVu Sans Mono Bold;
reverse video swaps the cell's colours. A ``tty_background`` field (0-15, -1 the default), when the
dataset has one, paints the cells' backgrounds. The cursor is an outlined block, as xterm shows an
unfocused window's cursor, so the glyph under it stays readable.

The palette is xterm's default one (its 16 colours, then the 6x6x6 cube and the grey ramp for the
256-colour indices, kept for callers that hold 256-colour screens of their own). The fonts are
DejaVu Sans Mono and its bold, which ship inside matplotlib: the picture is the same on every
machine.
"""
from __future__ import annotations

import functools
import os

import numpy as np

REVERSE = 16
BRIGHT = 8


def xterm_palette() -> np.ndarray:
    """``[256, 3]`` uint8: xterm's 16 system colours, the 6x6x6 cube, the 24 greys."""
    base = [(0, 0, 0), (205, 0, 0), (0, 205, 0), (205, 205, 0), (0, 0, 238), (205, 0, 205), (0, 205, 205),
            (229, 229, 229), (127, 127, 127), (255, 0, 0), (0, 255, 0), (255, 255, 0), (92, 92, 255),
            (255, 0, 255), (0, 255, 255), (255, 255, 255)]
    steps = [0, 95, 135, 175, 215, 255]
    cube = [(steps[r], steps[g], steps[b]) for r in range(6) for g in range(6) for b in range(6)]
    greys = [(8 + 10 * i,) * 3 for i in range(24)]
    return np.array(base + cube + greys, dtype=np.uint8)


PALETTE = xterm_palette()
DEFAULT_FG = 7
DEFAULT_BG = 0


def font_path(name: str) -> str:
    """A font file that ships with matplotlib (DejaVu family)."""
    import matplotlib
    path = os.path.join(matplotlib.get_data_path(), "fonts", "ttf", name)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: matplotlib's DejaVu fonts are missing (reinstall matplotlib)")
    return path


@functools.lru_cache(maxsize=8)
def fonts(size: int):
    """(regular, bold) DejaVu Sans Mono at ``size`` points, and the cell ``(width, height)`` in pixels."""
    from PIL import ImageFont
    regular = ImageFont.truetype(font_path("DejaVuSansMono.ttf"), size)
    bold = ImageFont.truetype(font_path("DejaVuSansMono-Bold.ttf"), size)
    ascent, descent = regular.getmetrics()
    return regular, bold, (int(np.ceil(regular.getlength("M"))), ascent + descent)


@functools.lru_cache(maxsize=4096)
def _glyph(ch: str, bold: bool, size: int):
    """The coverage mask (mode L) of one character in one cell."""
    from PIL import Image, ImageDraw
    regular, heavy, (w, h) = fonts(size)
    mask = Image.new("L", (w, h), 0)
    ImageDraw.Draw(mask).text((0, 0), ch, fill=255, font=heavy if bold else regular)
    return mask


def cell_colours(chars: np.ndarray, colors: np.ndarray,
                 background: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per cell: foreground RGB, background RGB ``[rows, cols, 3]`` and bold ``[rows, cols]``, as the
    terminal showed them (reverse video applied)."""
    c = colors.astype(np.int16)
    reverse = c >= REVERSE
    fg_index = np.where(reverse, c - REVERSE, c) % 16
    # NLE's encoding stores a blank cell's colour as 0: a reversed blank shows the default foreground
    blank = (chars == 32) | (chars == 0)
    fg_index = np.where(blank & reverse & (fg_index == 0), DEFAULT_FG, fg_index)
    if background is None:
        bg_index = np.full(c.shape, DEFAULT_BG, np.int16)
    else:
        b = background.astype(np.int16)
        bg_index = np.where(b < 0, DEFAULT_BG, b % 16)
    fg, bg = PALETTE[fg_index], PALETTE[bg_index]
    fg, bg = np.where(reverse[..., None], bg, fg), np.where(reverse[..., None], fg, bg)
    return fg, bg, fg_index >= BRIGHT


def draw_screen(chars: np.ndarray, colors: np.ndarray, cursor=None, background: np.ndarray | None = None,
                size: int = 14, cursor_rgb=(255, 200, 0)):
    """A PIL RGB image of one screen: ``rows * cell_h`` by ``cols * cell_w`` pixels (``cell_size``)."""
    from PIL import Image, ImageDraw
    _, _, (w, h) = fonts(size)
    rows, cols = chars.shape
    fg, bg, bold = cell_colours(chars, colors, background)
    # backgrounds as one array (each cell a w x h block), then the glyphs pasted through their masks
    img = Image.fromarray(np.repeat(np.repeat(bg, h, axis=0), w, axis=1), "RGB")
    for r in range(rows):
        for c in range(cols):
            code = int(chars[r, c])
            if code in (0, 32):
                continue
            ch = chr(code) if code < 128 else bytes([code]).decode("cp437")
            img.paste(tuple(int(v) for v in fg[r, c]), (c * w, r * h), _glyph(ch, bool(bold[r, c]), size))
    if cursor is not None:
        y, x = int(cursor[0]), int(cursor[1])
        if 0 <= y < rows and 0 <= x < cols:  # (rows, cols) is NLE's "offscreen"
            ImageDraw.Draw(img).rectangle([x * w, y * h, x * w + w - 1, y * h + h - 1], outline=cursor_rgb)
    return img


def cell_size(size: int = 14) -> tuple[int, int]:
    """(width, height) of one cell in pixels at font ``size``."""
    return fonts(size)[2]
