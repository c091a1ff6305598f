"""NetHack ttyrec decoding: containers (``container``), terminal emulation (``terminal``, with the
compiled engine in ``_kernel``) and the glyph tables that fold line drawing to NLE's ASCII
(``charmaps``).

Typical use::

    from ldd_data.sources.ttyrec import decode, TtyrecError
    for batch in decode(["part1.ttyrec.bz2", "part2.ttyrec.bz2"], batch_size=1024):
        batch.tty_chars, batch.tty_colors, batch.tty_cursor, batch.timestamp, batch.action
"""
from .container import (MAX_RECORD_BYTES, Record, RecordBlock, TtyrecError, TtyrecInfo, detect,
                        iter_blocks, iter_parts, iter_records, open_decompressed)
from .terminal import (COLS, KEY_DTYPE, ROWS, SCORE_DTYPE, FrameBatch, Geometry, Terminal, decode,
                       decode_records, scan_geometry)

__all__ = ["TtyrecError", "TtyrecInfo", "Record", "RecordBlock", "detect", "iter_records",
           "iter_parts", "iter_blocks", "open_decompressed", "MAX_RECORD_BYTES", "Terminal",
           "Geometry", "FrameBatch", "KEY_DTYPE", "SCORE_DTYPE", "scan_geometry", "decode",
           "decode_records", "ROWS", "COLS"]
