"""Pictures of a dataset's steps (`ldd-data render`, `ldd-data show --png`).

A step is drawn from the fields it has: a terminal screen (``tty_chars`` + ``tty_colors``, the
cursor from ``tty_cursor``; ``render_terminal``) when there is one, else the first grid of ids as
coloured cells with a legend (``render_grid``); below it a caption with the episode's language
(task, instruction, goal, the start of the manual), the step's text fields and its action. One step
is a PNG; a range of steps a GIF (Pillow) or an MP4 (imageio's ffmpeg plugin, ``pip install
ldd[video]``), one frame per step, all frames of one size.

Files are written under a temporary name in the same folder and renamed into place.
"""
from __future__ import annotations

import textwrap
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import render_grid, render_terminal
from .format.dataset import Dataset
from .format.files import DatasetError
from .format.schema import EPISODE_LANGUAGE
from .show import action_text, key_name

FORMATS = {".png": "PNG", ".gif": "GIF", ".mp4": "MP4"}
CAPTION_RGB = (30, 30, 30)
MANUAL_LINES = 3  # the manual is long: its first lines, then an ellipsis


@dataclass
class Layout:
    """What a dataset's pictures are made of (chosen once per render)."""
    screen: bool                 # a terminal screen (else a grid, else text only)
    grid: str | None             # the grid field drawn
    texts: list[str]             # step text fields for the caption
    names: dict[int, str]        # entity names of the grid's ids


def layout(ds: Dataset) -> Layout:
    spec = {f.name: f for f in ds.fields}
    texts = [f.name for f in ds.fields if f.kind == "text" and not f.dense]
    if "tty_chars" in spec and "tty_colors" in spec:
        return Layout(True, None, [t for t in texts if t != "status"], {})  # the status rows are on screen
    grids = [f for f in ds.fields
             if f.dense and len(f.shape) in (2, 3) and f.dtype.startswith(("uint", "int"))]
    if grids:
        return Layout(False, grids[0].name, texts, render_grid.entity_names(grids[0]))
    return Layout(False, None, texts, {})


def parse_steps(spec: str | None, length: int, episode_id: int) -> range:
    """``A:B`` (B excluded), ``A:`` (to the end), ``A`` (one step); checked against the episode."""
    if spec is None or spec == "":
        return range(0, 1)
    try:
        if ":" in spec:
            a, b = spec.split(":", 1)
            start, stop = int(a or 0), (int(b) if b else length)
        else:
            start = int(spec)
            stop = start + 1
    except ValueError:
        raise ValueError(f"--steps {spec!r}: use A:B, A: or A (step numbers)") from None
    if not 0 <= start < length or stop <= start:
        raise ValueError(f"--steps {spec}: episode {episode_id} has steps 0..{length - 1}")
    return range(start, min(stop, length))


def caption_lines(ds: Dataset, info: dict, t: int, step: dict, lay: Layout, width_chars: int) -> list[str]:
    """The caption of step ``t``: where it is, the episode's language, the step's text, its action."""
    lines = [f"{ds.name}  episode {info['episode_id']} ({info['split']})  step {t} of {info['length']}"]
    for k in EPISODE_LANGUAGE:
        text = info.get(k)
        if not text:
            continue
        wrapped = textwrap.wrap(f"{k}: {text}", width_chars, subsequent_indent="  ")
        keep = MANUAL_LINES if k == "manual" else 2
        lines += wrapped[:keep] + (["  ..."] if len(wrapped) > keep else [])
    for name in lay.texts:
        v = step[name][0]
        if v:
            lines.append(textwrap.shorten(f"{name}: {' | '.join(str(v).splitlines())}", width_chars,
                                          placeholder=" ..."))
    if "action" in step:
        a = step["action"][0]
        lines.append(f"action: {action_text(ds, int(a)) if a is not None and a >= 0 else '-'}")
    if lay.screen and "keys" in step and step["keys"][0]:  # every key pressed on this screen (ttyrec)
        lines.append(textwrap.shorten("keys: " + " ".join(key_name(int(k)) for k in step["keys"][0]),
                                      width_chars, placeholder=" ..."))
    return lines


def _picture(ds: Dataset, lay: Layout, step: dict, size: int, cell: int, legend_ids, font):
    if lay.screen:
        background = step["tty_background"][0] if "tty_background" in step else None
        cursor = step["tty_cursor"][0] if "tty_cursor" in step else None
        return render_terminal.draw_screen(step["tty_chars"][0], step["tty_colors"][0], cursor, background,
                                           size)
    if lay.grid is None:
        return None
    from PIL import Image
    grid = render_grid.draw_grid(step[lay.grid][0], lay.names, cell, font)
    legend = render_grid.draw_legend(legend_ids, lay.names, font)
    if legend is None:
        return grid
    img = Image.new("RGB", (grid.width + 12 + legend.width, max(grid.height, legend.height)), (255, 255, 255))
    img.paste(grid, (0, 0))
    img.paste(legend, (grid.width + 12, 0))
    return img


def frames(ds: Dataset, episode_id: int, steps: range, size: int = 14) -> list:
    """PIL images of the steps, one size for all (the largest picture and caption)."""
    from PIL import Image, ImageDraw, ImageFont
    info = ds.episode_info(episode_id)
    lay = layout(ds)
    window = ds.window(episode_id, steps.start, len(steps))
    font = ImageFont.truetype(render_terminal.font_path("DejaVuSans.ttf"), max(9, size - 2))
    cell = 0
    legend_ids: list[int] = []
    if lay.grid is not None:
        g = np.asarray(window[lay.grid])
        cell = render_grid.cell_pixels(render_grid.layers(g[0]).shape)
        legend_ids = sorted(int(i) for i in np.unique(g))
    pictures, captions = [], []
    for k, t in enumerate(steps):
        step = {n: v[k:k + 1] for n, v in window.items()}
        pic = _picture(ds, lay, step, size, cell, legend_ids, font)
        width = pic.width if pic is not None else 640
        chars = max(40, int(width / (0.55 * font.size)))
        pictures.append(pic)
        captions.append(caption_lines(ds, info, t, step, lay, chars))
    line_h = font.size + 4
    width = max([p.width for p in pictures if p is not None] + [640])
    pic_h = max([p.height for p in pictures if p is not None] + [0])
    height = pic_h + 8 + line_h * max(len(c) for c in captions) + 6
    out = []
    for pic, cap in zip(pictures, captions):
        img = Image.new("RGB", (width, height), (255, 255, 255))
        if pic is not None:
            img.paste(pic, (0, 0))
        d = ImageDraw.Draw(img)
        for i, line in enumerate(cap):
            d.text((6, pic_h + 8 + i * line_h), line, fill=CAPTION_RGB, font=font)
        out.append(img)
    return out


def write(images: list, out: str | Path, fps: float = 4.0) -> Path:
    """PNG (one image), GIF or MP4 (one frame per image), atomically."""
    path = Path(out)
    kind = FORMATS.get(path.suffix.lower())
    if kind is None:
        raise ValueError(f"{path}: the picture's name ends in .png, .gif or .mp4")
    if kind == "PNG" and len(images) != 1:
        raise ValueError(f"{path}: a PNG holds one step; name a .gif or .mp4 for {len(images)} steps")
    tmp = path.with_name(f".tmp-{path.name}")
    path.parent.mkdir(parents=True, exist_ok=True)
    if kind == "PNG":
        images[0].save(tmp, format="PNG", optimize=True)
    elif kind == "GIF":
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], loop=0,
                       duration=int(round(1000 / fps)), optimize=False)
    else:
        _write_mp4(images, tmp, fps)
    tmp.replace(path)
    return path


def _write_mp4(images: list, tmp: Path, fps: float) -> None:
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401  (the ffmpeg that imageio writes MP4 with)
    except ImportError:
        raise DatasetError(f"{tmp.name[5:]}: MP4 needs imageio and imageio-ffmpeg "
                           "(pip install 'ldd[video]'); .gif needs nothing more") from None
    arrays = [np.asarray(im) for im in images]
    h, w = arrays[0].shape[:2]  # H.264 wants even sides
    arrays = [np.pad(a, ((0, h % 2), (0, w % 2), (0, 0)), constant_values=255) for a in arrays]
    imageio.mimwrite(tmp, arrays, format="FFMPEG", fps=fps, codec="libx264", macro_block_size=1)


def render(ds: Dataset, episode_id: int, out: str | Path, steps: str | None = None, fps: float = 4.0,
           size: int = 14) -> dict:
    """Draw ``steps`` of one episode into ``out``; returns what was written."""
    info = ds.episode_info(episode_id)  # KeyError naming the episode when there is none
    span = parse_steps(steps, int(info["length"]), episode_id)
    images = frames(ds, episode_id, span, size)
    path = write(images, out, fps)
    return {"path": str(path), "frames": len(images), "width": images[0].width, "height": images[0].height,
            "steps": [span.start, span.stop]}
