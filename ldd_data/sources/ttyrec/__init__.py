"""NetHack ttyrec decoding: containers (``container``), terminal emulation (``terminal``) and the
glyph tables that fold line drawing to NLE's ASCII (``charmaps``).

Typical use::

    from ldd_data.sources.ttyrec import decode, TtyrecError
    for batch in decode(["part1.ttyrec.bz2", "part2.ttyrec.bz2"], batch_size=1024):
        batch.tty_chars, batch.tty_colors, batch.tty_cursor, batch.timestamp, batch.action
"""
from .container import (MAX_RECORD_BYTES, Record, TtyrecError, TtyrecInfo, detect, iter_parts,
                        iter_records, open_decompressed)
from .terminal import (COLS, ROWS, FrameBatch, Geometry, Terminal, decode, decode_records,
                       scan_geometry)

__all__ = ["TtyrecError", "TtyrecInfo", "Record", "detect", "iter_records", "iter_parts",
           "open_decompressed", "MAX_RECORD_BYTES", "Terminal", "Geometry", "FrameBatch",
           "scan_geometry", "decode", "decode_records", "ROWS", "COLS"]
