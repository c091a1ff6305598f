"""The tty screen NetHack draws and NLE records: its size and where the language is on it.

One home for the numbers that the ttyrec decoder (the crop it hands back), the NetHack screen
readers (message and status rows) and the training side's NetHack encoder (``ldd_train``) share.
"""
from __future__ import annotations

ROWS, COLS = 24, 80
MESSAGE_ROW = 0       # the message line
STATUS_ROW = 22       # the first of the two status lines (rows 22-23); the map is in between

__all__ = ["COLS", "MESSAGE_ROW", "ROWS", "STATUS_ROW", "terminal_sizes"]


def terminal_sizes(episodes) -> dict[str, int]:
    """Episodes per terminal size ("COLSxROWS") of a dataset's episode table, where the episodes
    say (NetHack ttyrec ingest records the inferred size in ``metadata.terminal``); {} otherwise."""
    import json
    from collections import Counter

    sizes: Counter = Counter()
    for meta in episodes["metadata"].to_pylist():
        if meta and '"terminal"' in meta:
            t = json.loads(meta).get("terminal") or {}
            if "cols" in t and "rows" in t:
                sizes[f"{t['cols']}x{t['rows']}"] += 1
    return dict(sorted(sizes.items(), key=lambda kv: -kv[1]))
