"""Render one step of a dataset as text for humans (`ldd-data show`, with a label set's pseudo-action
beside the stored one), and the label-set lines of `ldd-data info`."""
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


KEY_NAMES = {8: "BS", 9: "TAB", 10: "LF", 13: "CR", 27: "ESC", 32: "SPACE", 127: "DEL"}


def key_name(code: int) -> str:
    """A keypress byte as a person would name it: ``','``, ``'k'``, ``^D``, ``ESC``, ``M-a``."""
    if code in KEY_NAMES:
        return KEY_NAMES[code]
    if 32 < code < 127:
        return repr(chr(code))
    if 0 <= code < 32:
        return "^" + chr(code + 64)
    if 128 <= code < 256:  # NetHack's meta keys (M-x is x with the high bit set)
        return "M-" + key_name(code - 128).strip("'")
    return "?"


def keypress_actions(ds: Dataset) -> bool:
    """True when the dataset's actions are keypress bytes (NetHack: a terminal, or said so)."""
    spec = {f.name: f for f in ds.fields}
    action = spec.get("action")
    return "tty_chars" in spec or (action is not None and "keypress" in (action.description or ""))


def action_text(ds: Dataset, code: int) -> str:
    """``44 (',')`` for a NetHack key, else the number."""
    return f"{code} ({key_name(code)})" if keypress_actions(ds) and code >= 0 else str(code)


def label_set_lines(ds: Dataset) -> list[str]:
    """One line per label set of ``ds``: name, steps labelled, the model (kind, hash, training steps),
    when it was made; read from each set's manifest (nothing rescanned)."""
    from .label import label_sets_stats
    sets = label_sets_stats(ds)
    if not sets:
        return []
    out = ["label sets:"]
    for name, ls in sorted(sets.items()):
        m = ls.get("model") or {}
        made = [str(m.get("kind", "?")), str(m.get("sha256") or "")[:12]]
        if m.get("steps") is not None:
            made.append(f"{m['steps']} steps")
        if m.get("held_out_accuracy") is not None:
            made.append(f"held-out accuracy {m['held_out_accuracy']:.3f}")
        state = "" if ls.get("complete", True) else f" (incomplete: {ls['shards']} of {ls['of']} shards)"
        out.append(f"  {name:<16} {ls['labelled_steps']:>10} steps labelled{state}  model "
                   f"{' '.join(x for x in made if x)}  made {ls.get('created_at') or '-'}")
    return out


def pseudo_action_text(ds: Dataset, labels: str, offset: int) -> str:
    """The label set's action at global step ``offset`` and its confidence, as ``show`` prints it."""
    from .format.labels import open_labels
    labelled = open_labels(ds, labels)
    a, conf = labelled.labels.get(offset, offset + 1)
    if int(a[0]) < 0:
        return f"pseudo:{labels}: none (nothing inferred: an episode's last step)"
    return f"pseudo:{labels}: {action_text(ds, int(a[0]))} (confidence {float(conf[0]):.4f})"


def render_step(ds: Dataset, episode_id: int, t: int, labels: str | None = None) -> str:
    """The step as text; ``labels``: a label set whose action (and confidence) is shown beside the
    stored action."""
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
            a = raw["action"]
            shown = action_text(ds, int(a)) if a is not None else a
            L.append(f"action: {shown} (source: {raw['action_source']})")
            if labels:
                L.append(pseudo_action_text(ds, labels, offset))
        else:
            L.append(f"{f.name}: {raw[f.name]!r}")
    if labels and not any(f.kind == "action" for f in ds.fields):
        L.append(pseudo_action_text(ds, labels, offset))
    L.append(f"done: {raw['done']}  reward: {raw['reward']}  timestamp: {raw['timestamp']}")
    return "\n".join(L)
