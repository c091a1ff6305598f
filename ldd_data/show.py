"""Render one step of a dataset as text for humans (`ldd-data show`)."""
from __future__ import annotations

import numpy as np

from .format.dataset import Dataset
from .format.schema import EPISODE_LANGUAGE


def render_grid(a: np.ndarray, as_text: bool) -> list[str]:
    if a.ndim == 2 and as_text:
        return ["".join(chr(c) if 32 <= c < 127 else " " if c in (0, 32) else "?" for c in row) for row in a]
    if a.ndim == 2 and a.size and a.min() >= 0 and a.max() < 36:  # one character per cell
        digits = "0123456789abcdefghijklmnopqrstuvwxyz"
        return ["".join(digits[int(v)] for v in row) for row in a]
    if a.ndim == 2:
        w = max(len(str(int(a.max()))), len(str(int(a.min())))) if a.size else 1
        return [" ".join(f"{int(v):>{w}}" for v in row) for row in a]
    if a.ndim == 3:  # [H, W, C]: one block per channel
        out = []
        for c in range(a.shape[-1]):
            out.append(f"[channel {c}]")
            out += render_grid(a[..., c], False)
        return out
    return [np.array2string(a, threshold=200)]


def render_step(ds: Dataset, episode_id: int, t: int) -> str:
    info = ds.episode_info(episode_id)
    step = ds.window(episode_id, t, 1)
    # columns as stored, so that a missing value prints as None rather than the reader's fill
    offset = int(info["offset"]) + t
    table, _ = ds.read(offset, offset + 1, fields=[f.name for f in ds.fields if not f.dense])
    raw = {n: table[n][0].as_py() for n in table.column_names}
    L = [f"episode {episode_id} ({info['split']}, {info['source']}) step {t} of {info['length']}"]
    for k in sorted(EPISODE_LANGUAGE, key=lambda k: k == "manual"):  # the long manual last
        if info.get(k):
            L.append(f"{k}: {info[k]}")
    for f in ds.fields:
        v = step[f.name]
        if f.dense:
            a = v[0]
            if a.ndim >= 2:
                L.append(f"{f.name} {list(a.shape)} {f.dtype}:")
                as_text = f.dtype == "uint8" and "char" in f.name
                L += [("|" + line + "|") if as_text else line for line in render_grid(a, as_text)]
            else:
                L.append(f"{f.name}: {a.tolist()}")
        elif f.kind == "action":
            L.append(f"action: {raw['action']} (source: {raw['action_source']})")
        else:
            L.append(f"{f.name}: {raw[f.name]!r}")
    L.append(f"done: {raw['done']}  reward: {raw['reward']}  timestamp: {raw['timestamp']}")
    return "\n".join(L)
