"""Decoding chunks ahead on threads of their own: the Numba kernels that call the codec libraries
without the GIL, and ``Pending``, a chunk on its way from the reading thread to a decode thread.

Split from the array reader (``zarr_read``) along the thread boundary: everything here runs on, or
hands work to, the decode threads; the reader keeps all bookkeeping on the reading thread and only
meets this module through ``Pending``. The array a ``Pending`` belongs to is duck-typed (its
``kind``, ``_decode``, ``_decode_rows``, ``_check`` and ``_finish``), so this module does not import
the reader. A chunk reaches a kernel as rows of library calls (``FastShardArray._rows``): one for a
zstd or legacy lz4 chunk, one per LZ4 block of a Blosc frame.
"""
from __future__ import annotations

import ctypes
from typing import Any

import numpy as np

from ..jit import HAVE_NUMBA
from . import chunk_codecs

_many: dict[str, object] = {}  # library kind ("zstd" or "lz4") -> its compiled kernel, or False (none)


def _decode_many(codec: str):
    """A Numba kernel (nogil) calling ZSTD_decompress or LZ4_decompress_safe for a run of rows,
    or None (no Numba or no library): a decode thread then needs the GIL once per run, not three
    times per chunk, which otherwise costs more in hand-offs between threads than the decode it moves."""
    if (chunk_codecs.ZSTD if codec == "zstd" else chunk_codecs.LZ4) is None:
        return None  # checked per call: tests switch decoders
    if codec not in _many:
        _many[codec] = False
        try:
            zstd, lz4 = chunk_codecs.ZSTD, chunk_codecs.LZ4
            fn = zstd[0] if codec == "zstd" and zstd is not None else lz4 if codec == "lz4" else None
            if fn is None or not HAVE_NUMBA:
                return None
            import numba
            u = ctypes.c_size_t  # pointers as integers: the same ABI, and what Numba passes freely
            addr = ctypes.cast(fn, ctypes.c_void_p).value
            if codec == "zstd":
                zd = ctypes.CFUNCTYPE(u, u, u, u, u)(addr)

                @numba.njit(nogil=True)
                def many(args, res):  # args rows: dst, capacity, src, src length
                    for j in range(args.shape[0]):
                        res[j] = zd(args[j, 0], args[j, 1], args[j, 2], args[j, 3])
            else:
                i32 = ctypes.c_int
                lz = ctypes.CFUNCTYPE(i32, u, u, i32, i32)(addr)

                @numba.njit(nogil=True)
                def many(args, res):  # the same rows; lz4 takes (src, dst, src length, capacity)
                    for j in range(args.shape[0]):
                        res[j] = lz(args[j, 2], args[j, 0], np.int32(args[j, 3]), np.int32(args[j, 1]))

            many(np.zeros((0, 4), np.uint64), np.zeros(0, np.uint64))  # compile now, on the caller's thread
            _many[codec] = many
        except Exception:  # any trouble: the plain Python decode
            _many[codec] = False
    return _many[codec] or None


class Pending:
    """A chunk being decoded ahead: its buffer, its stored bytes (or the error reading them), and
    once ``submit_groups`` has sent it to a decode thread, the future of its run of chunks."""
    __slots__ = ("array", "i", "buf", "raw", "error", "fut", "pos", "rows", "post")

    def __init__(self, array: Any, i: int, buf: np.ndarray, raw: bytes | None,
                 error: BaseException | None = None):
        self.array, self.i, self.buf, self.raw, self.error = array, i, buf, raw, error
        self.fut, self.pos = None, 0
        # the library calls that decode it (None: array._decode in Python), what follows them
        self.rows: list[tuple[int, int, int, int]] | None = None
        self.post = None

    @staticmethod
    def submit_groups(pool, items: list[Pending], groups: int) -> None:
        """Split ``items`` into ``groups`` runs in reading order and decode each on ``pool``."""
        items = [it for it in items if it.error is None]
        if not items:
            return
        by_kind: dict[str | None, list[Pending]] = {}  # a dataset may mix codecs (absorbed shards)
        for it in items:
            by_kind.setdefault(it.array.kind if it.rows is not None else None, []).append(it)
        for kind, group in by_kind.items():
            Pending._submit(pool, group, groups, None if kind is None else _decode_many(kind))

    @staticmethod
    def _submit(pool, items: list[Pending], groups: int, many) -> None:
        per = -(-len(items) // groups)
        for j in range(0, len(items), per):
            run = items[j:j + per]
            if many is not None:
                rows = [r for it in run for r in it.rows]
                args = np.array(rows, np.uint64).reshape(len(rows), 4)
                res = np.zeros(len(rows), np.uint64)
                fut = pool.submit(many, args, res)
                fut.codes = res
                pos = 0
                for it in run:
                    it.fut, it.pos = fut, pos
                    pos += len(it.rows)
            else:
                fut = pool.submit(Pending._decode_run, run)
                fut.codes = None
                for pos, it in enumerate(run):
                    it.fut, it.pos = fut, pos

    @staticmethod
    def _decode_run(run: list[Pending]) -> list[BaseException | None]:
        errors: list[BaseException | None] = []
        for it in run:
            try:
                if it.rows is None:
                    it.array._decode(it.i, it.buf, it.raw)
                else:  # no kernel: the same library calls through ctypes
                    it.array._decode_rows(it.i, it.buf, it.raw, it.rows, it.post)
                errors.append(None)
            except BaseException as e:
                errors.append(e)
        return errors

    def finish(self) -> bool:
        """On the reading thread: True once the buffer holds the chunk; raises its error (with the
        file name); False when it was never decoded (its task did not run)."""
        if self.error is not None:
            raise self.error
        if self.fut is None:
            return False
        try:
            out = self.fut.result()
        except BaseException:  # cancelled: the pool was shut down
            return False
        if self.fut.codes is not None:
            lz4 = self.array.kind == "lz4"
            for k, row in enumerate(self.rows):
                r = int(self.fut.codes[self.pos + k])
                # lz4's int result was stored as uint64: back to its sign
                self.array._check(self.i, r - (1 << 64) if lz4 and r >= 1 << 63 else r, row[1])
            self.array._finish(self.post, self.buf)
        elif out[self.pos] is not None:
            raise out[self.pos]
        self.raw = None
        return True

