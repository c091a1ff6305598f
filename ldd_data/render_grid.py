"""Grids of entity ids (Messenger's ``symbols [10, 10, 3]``, RTFM's ``[6, 6, 2]``, a segmentation map)
drawn as coloured cells with a legend of entity names.

Layer 0 fills a cell; each further layer that holds an id there is an inset square (Messenger's
agent over the cell it stands on, an RTFM monster over a floor item). An id's colour is fixed (a
qualitative palette indexed by id), so the same entity has the same colour in every picture.

Names come from the field's description when it lists them, as the environments write it
("2 airplane, 3 mage, ... 0 empty", "the agent without the message (15)"), or from
:func:`register_names`, which a package that knows a grid (``ldd_envs``) calls for its fields:
ldd_data never imports environments.
"""
from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np

from .format.schema import FieldSpec

EMPTY_RGB = (242, 242, 242)
GRID_LINE_RGB = (200, 200, 200)
# matplotlib's tab20 (light and dark of each hue), then tab20b: 40 colours before ids repeat
_QUALITATIVE = None
_REGISTERED: dict[tuple[str, str], dict[int, str]] = {}
_LISTED = re.compile(r"(?<![\w])(\d+) ([A-Za-z][\w\- ]*?)(?=\s*[,;)])")
_IN_PARENS = re.compile(r"channel \d+ ([^,;()]+?) \((\d+)\)")


def register_names(field: FieldSpec, names: Sequence[str] | dict[int, str]) -> None:
    """Entity names of the ids of ``field`` (matched by name and description), for legends."""
    table = dict(enumerate(names)) if not isinstance(names, dict) else dict(names)
    _REGISTERED[(field.name, field.description)] = {int(k): str(v) for k, v in table.items()}


def entity_names(field: FieldSpec) -> dict[int, str]:
    """``{id: name}`` for the ids of a grid field, as far as they are known (else empty)."""
    known = _REGISTERED.get((field.name, field.description))
    if known is not None:
        return known
    text = field.description or ""
    out = {int(i): name.strip() for i, name in _LISTED.findall(text)}
    out.update({int(i): name.strip() for name, i in _IN_PARENS.findall(text)})
    return out


def colour(i: int) -> tuple[int, int, int]:
    """The fixed colour of id ``i`` (0 is the empty cell)."""
    global _QUALITATIVE
    if i == 0:
        return EMPTY_RGB
    if _QUALITATIVE is None:
        import matplotlib
        cols = list(matplotlib.colormaps["tab20"].colors) + list(matplotlib.colormaps["tab20b"].colors)
        # dark shades first (tab20 alternates dark, light): neighbouring ids differ in hue
        order = cols[0:20:2] + cols[1:20:2] + cols[20:]
        _QUALITATIVE = [tuple(int(round(255 * v)) for v in c[:3]) for c in order]
    return _QUALITATIVE[(i - 1) % len(_QUALITATIVE)]


WALL_RGB = (96, 96, 96)


def fill(i: int, names: dict[int, str]) -> tuple[int, int, int]:
    """The colour a cell of id ``i`` is drawn in: walls grey (they are the frame, not the game)."""
    return WALL_RGB if names.get(i) == "wall" else colour(i)


def _ink(rgb) -> tuple[int, int, int]:
    """Black or white text, whichever reads on ``rgb``."""
    return (0, 0, 0) if 0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2] > 140 else (255, 255, 255)


def cell_pixels(shape: tuple[int, ...], width: int = 400) -> int:
    """Cell size in pixels: about ``width`` pixels across, between 3 and 48."""
    return int(max(3, min(48, width // max(shape[1], 1))))


def layers(grid: np.ndarray) -> np.ndarray:
    """``[H, W, layers]`` of a 2-d or 3-d grid."""
    return grid[..., None] if grid.ndim == 2 else grid


def draw_grid(grid: np.ndarray, names: dict[int, str], cell: int, font=None):
    """A PIL RGB image of one grid: each cell ``cell`` pixels square, labelled with the first letters
    of its entity's name when the cell is large enough to read them."""
    from PIL import Image, ImageDraw
    g = layers(grid)
    h, w, n = g.shape
    img = Image.new("RGB", (w * cell, h * cell), EMPTY_RGB)
    d = ImageDraw.Draw(img)
    for y in range(h):
        for x in range(w):
            x0, y0 = x * cell, y * cell
            top = 0
            for k in range(n):
                i = int(g[y, x, k])
                if i == 0:
                    continue
                inset = max(1, cell * k // 6) if top else 0  # inside what is drawn below it
                box = [x0 + inset, y0 + inset, x0 + cell - 1 - inset, y0 + cell - 1 - inset]
                d.rectangle(box, fill=fill(i, names))
                top = i
            if font is not None and top and cell >= 20 and names.get(top) != "wall":
                label = _short(names.get(top, str(top)))
                d.text((x0 + cell / 2, y0 + cell / 2), label, fill=_ink(fill(top, names)), font=font,
                       anchor="mm")
            if cell >= 8:
                d.rectangle([x0, y0, x0 + cell - 1, y0 + cell - 1], outline=GRID_LINE_RGB)
    return img


STOP_WORDS = {"the", "a", "an", "of", "with", "without", "to"}


def _short(name: str) -> str:
    """A cell label: the initials of a name's first two content words ("fire goblin" -> "fg", "the
    agent with the message" -> "am"), or a one-word name's first two letters."""
    words = [wd for wd in name.split() if wd.lower() not in STOP_WORDS] or name.split() or ["?"]
    return "".join(wd[0] for wd in words[:2]) if len(words) > 1 else words[0][:2]


def draw_legend(ids: Sequence[int], names: dict[int, str], font, row: int = 18):
    """A legend image: one row per id (swatch, id, name)."""
    from PIL import Image, ImageDraw
    ids = [i for i in ids if i != 0]
    if not ids:
        return None
    text = [f"{i:>3} {names.get(i, '?')}" for i in ids]
    width = int(max(font.getlength(t) for t in text)) + row + 12
    img = Image.new("RGB", (width, row * len(ids) + 4), (255, 255, 255))
    d = ImageDraw.Draw(img)
    for k, (i, t) in enumerate(zip(ids, text)):
        y = 2 + k * row
        d.rectangle([2, y + 2, row - 2, y + row - 2], fill=fill(i, names), outline=(90, 90, 90))
        d.text((row + 4, y + row / 2), t, fill=(0, 0, 0), font=font, anchor="lm")
    return img
