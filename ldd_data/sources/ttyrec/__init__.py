"""NetHack ttyrec decoding: containers (``container``), terminal emulation and the decode driver.

``decoder`` drives a decode and documents what the frames mean; ``geometry`` finds the terminal
size a part needs; ``engines`` apply records with the reference emulator (``terminal``) or its
compiled twin (``_kernel``; the compiled scan is ``_scan_kernel``); ``frames`` holds the batches
handed back; ``charmaps`` folds line drawing to NLE's ASCII.

Typical use::

    from ldd_data.sources.ttyrec import decode, TtyrecError
    for batch in decode(["part1.ttyrec.bz2", "part2.ttyrec.bz2"], batch_size=1024):
        batch.tty_chars, batch.tty_colors, batch.tty_cursor, batch.timestamp, batch.action
"""
from ..tty import COLS, ROWS
from .container import (MAX_RECORD_BYTES, Record, RecordBlock, TtyrecError, TtyrecInfo, detect,
                        iter_blocks, iter_parts, iter_records, open_decompressed)
from .decoder import decode, decode_records
from .frames import KEY_DTYPE, SCORE_DTYPE, FrameBatch
from .geometry import Geometry, scan_geometry
from .terminal import Terminal

__all__ = [
                        "COLS",
                        "KEY_DTYPE",
                        "MAX_RECORD_BYTES",
                        "ROWS",
                        "SCORE_DTYPE",
                        "FrameBatch",
                        "Geometry",
                        "Record",
                        "RecordBlock",
                        "Terminal",
                        "TtyrecError",
                        "TtyrecInfo",
                        "decode",
                        "decode_records",
                        "detect",
                        "iter_blocks",
                        "iter_parts",
                        "iter_records",
                        "open_decompressed",
                        "scan_geometry",
]
