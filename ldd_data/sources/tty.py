"""The tty screen NetHack draws and NLE records: its size and where the language is on it.

One home for the numbers that the ttyrec decoder (the crop it hands back), the NetHack screen
readers (message and status rows) and the training side's NetHack encoder (``ldd_train``) share.
"""
from __future__ import annotations

ROWS, COLS = 24, 80
MESSAGE_ROW = 0       # the message line
STATUS_ROW = 22       # the first of the two status lines (rows 22-23); the map is in between

__all__ = ["COLS", "MESSAGE_ROW", "ROWS", "STATUS_ROW"]
