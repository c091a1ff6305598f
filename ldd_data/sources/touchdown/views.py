"""What the agent sees at a step: the window of a panorama's segmentation map facing its heading,
and a templated caption of that window (the language description that the ``no-desc`` ablation removes).

Why a template: SymTouchdown's observations are segmentation class ids, and LDD pairs them with
synthetic captions of what lies to the left, ahead and to the right. The wording below is our own.

Conventions (docs/touchdown.md):

- A map is ``[H, W]`` class ids (``maj_ds_a10.npz``: 47 x 128) of an equirectangular panorama whose
  centre column faces the node's ``yaw``; column ``c`` covers the compass headings
  ``yaw + (c - W/2) * 360/W`` up to ``yaw + (c + 1 - W/2) * 360/W`` (degrees clockwise from north).
- The view facing heading ``h`` is the ``WINDOW`` (47) columns centred on the column that contains
  ``h``, wrapping around the panorama: its column 23 faces ``h`` (47 of 128 columns is about 132 degrees).
- The caption splits the view into left (columns 0-15), ahead (16-30) and right (31-46) and names, per
  part, the classes covering at least 1% of its pixels, largest first, with a quantity word.
"""
from __future__ import annotations

import hashlib
import os
import zipfile
from pathlib import Path

import numpy as np

WINDOW = 47
# Cityscapes train ids, the 19 classes of the SymTouchdown segmentation maps (ids outside 0-18 are
# unlabelled: counted in the part's area, never named).
CLASS_NAMES = ("road", "sidewalk", "building", "wall", "fence", "pole", "traffic light", "traffic sign",
               "vegetation", "terrain", "sky", "person", "rider", "car", "truck", "bus", "train",
               "motorcycle", "bicycle")
PARTS = (("On your left", 0, 16), ("Straight ahead", 16, 31), ("On your right", 31, 47))
# (lowest share of the part's pixels, quantity word), first match wins; below the last: not named
QUANTITIES = ((0.25, "lots of"), (0.08, "some"), (0.01, "a bit of"))
MAX_NAMED = 4  # classes named per part
NOTHING = "nothing recognised"


def facing_column(heading: float, yaw: float, width: int) -> int:
    """The column of a ``width``-column panorama (centre facing ``yaw``) that contains ``heading``."""
    rel = (float(heading) - float(yaw)) % 360.0
    return int(np.floor(rel * width / 360.0 + width / 2)) % width


def view_window(seg: np.ndarray, heading: float, yaw: float, window: int = WINDOW) -> np.ndarray:
    """The ``[H, window]`` columns of ``seg`` centred on the heading (wrapping around)."""
    w = seg.shape[1]
    c = facing_column(heading, yaw, w)
    cols = (np.arange(window) - window // 2 + c) % w
    return np.ascontiguousarray(seg[:, cols])


def describe_part(part: np.ndarray) -> str:
    """``"lots of building, some sky"``, or ``NOTHING``: the quantity phrases of one part of the view."""
    counts = np.bincount(part.ravel().astype(np.int64), minlength=len(CLASS_NAMES))[: len(CLASS_NAMES)]
    share = counts / max(part.size, 1)
    order = sorted(range(len(CLASS_NAMES)), key=lambda k: (-counts[k], k))
    phrases = []
    for k in order:
        word = next((w for lo, w in QUANTITIES if share[k] >= lo), None)
        if word is None:
            break
        phrases.append(f"{word} {CLASS_NAMES[k]}")
        if len(phrases) == MAX_NAMED:
            break
    return ", ".join(phrases) if phrases else NOTHING


def caption(view: np.ndarray) -> str:
    """The caption of one ``[H, 47]`` view: ``"On your left: ... Straight ahead: ... On your right: ..."``."""
    if view.shape[1] != WINDOW:
        raise ValueError(f"a view is {WINDOW} columns wide, got {view.shape[1]}")
    return " ".join(f"{name}: {describe_part(view[:, a:b])}." for name, a, b in PARTS)


class SegmentationError(ValueError):
    """A segmentation-maps file that cannot be used (the message names it)."""


class SegmentationMaps:
    """Per-panorama class-id maps from an ``.npz`` keyed by panoid, read lazily (one member per lookup)."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not zipfile.is_zipfile(self.path):  # np.load would guess at other formats (and pickles)
            raise SegmentationError(f"{self.path}: not a .npz of segmentation maps (not a zip archive)")
        try:
            self._npz = np.load(self.path, allow_pickle=False)
            self.keys = frozenset(self._npz.files)
            first = self._npz[next(iter(self._npz.files))] if self.keys else None
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
            raise SegmentationError(f"{self.path}: not a readable .npz of segmentation maps ({e})") from None
        if first is None:
            raise SegmentationError(f"{self.path}: no segmentation maps in the file")
        if first.ndim != 2 or first.shape[1] < WINDOW:
            raise SegmentationError(f"{self.path}: maps must be [rows, columns >= {WINDOW}] class ids, "
                                    f"got {first.shape}")
        self.shape = tuple(first.shape)
        h = hashlib.sha256()
        with open(self.path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        self.sha256 = h.hexdigest()

    def __contains__(self, panoid: str) -> bool:
        return panoid in self.keys

    def __len__(self) -> int:
        return len(self.keys)

    def get(self, panoid: str) -> np.ndarray:
        if panoid not in self.keys:
            raise KeyError(f"no segmentation map for panorama {panoid} in {self.path.name}")
        m = self._npz[panoid]
        if m.shape != self.shape:
            raise ValueError(f"segmentation map of {panoid} has shape {m.shape}, the others {self.shape}")
        if m.size and (m.min() < 0 or m.max() > 255):
            raise ValueError(f"segmentation map of {panoid} has class ids outside 0-255")
        return m.astype(np.uint8, copy=False)

    def close(self) -> None:
        self._npz.close()
