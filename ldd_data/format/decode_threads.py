"""Decoding chunks ahead on threads of their own: the Numba kernels that call the codec libraries
without the GIL, and ``Pending``, a chunk on its way from the reading thread to a decode thread.

Split from the array reader (``zarr_read``) along the thread boundary: everything here runs on, or
hands work to, the decode threads; the reader keeps all bookkeeping on the reading thread and only
meets this module through ``Pending``. The array a ``Pending`` belongs to is duck-typed (its
``codec``, ``_nbytes``, ``_decode`` and ``_check``), so this module does not import the reader.
"""
from __future__ import annotations

import ctypes
from typing import Any

import numpy as np

from ..jit import HAVE_NUMBA
from . import chunk_codecs
from .chunk_codecs import ctypes_addr

_many: dict[str, object] = {}  # codec -> its compiled kernel, or False (none)


def _decode_many(codec: str):
    """A Numba kernel (nogil) calling ZSTD_decompress or LZ4_decompress_safe for a run of chunks,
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
    __slots__ = ("array", "i", "buf", "raw", "error", "fut", "pos")

    def __init__(self, array: Any, i: int, buf: np.ndarray, raw: bytes | None,
                 error: BaseException | None = None):
        self.array, self.i, self.buf, self.raw, self.error = array, i, buf, raw, error
        self.fut, self.pos = None, 0

    @staticmethod
    def submit_groups(pool, items: list[Pending], groups: int) -> None:
        """Split ``items`` into ``groups`` runs in reading order and decode each on ``pool``."""
        items = [it for it in items if it.error is None]
        if not items:
            return
        by_codec: dict[str, list[Pending]] = {}  # a dataset may mix codecs (absorbed shards)
        for it in items:
            by_codec.setdefault(it.array.codec, []).append(it)
        for codec, group in by_codec.items():
            Pending._submit(pool, group, groups, _decode_many(codec), 4 if codec == "lz4" else 0)

    @staticmethod
    def _submit(pool, items: list[Pending], groups: int, many, skip: int) -> None:
        per = -(-len(items) // groups)
        for j in range(0, len(items), per):
            run = items[j:j + per]
            if many is not None:  # the source skips lz4's size header; the length, the crc tail too
                args = np.array([(it.buf.ctypes.data, it.array._nbytes, ctypes_addr(it.raw) + skip,
                                  len(it.raw) - 4 - skip) for it in run], np.uint64)
                res = np.zeros(len(run), np.uint64)
                fut = pool.submit(many, args, res)
                fut.codes = res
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
                it.array._decode(it.i, it.buf, it.raw)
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
            r = int(self.fut.codes[self.pos])
            # lz4's int result was stored as uint64: back to its sign
            self.array._check(self.i, r - (1 << 64) if self.array.codec == "lz4" and r >= 1 << 63 else r)
        elif out[self.pos] is not None:
            raise out[self.pos]
        self.raw = None
        return True

