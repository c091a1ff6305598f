"""The chunk codecs of our Zarr arrays, and the C libraries that decode them fastest.

libzstd and liblz4 are loaded here once, through ctypes (``ZSTD``, ``LZ4``; None when a library is
missing, and numcodecs decodes instead). Split from the array reader so that the reader and the
decode threads (``decode_threads``) use one loaded copy, and tests switch decoders in one place
(``monkeypatch.setattr(chunk_codecs, "ZSTD", None)``).
"""
from __future__ import annotations

import ctypes
import ctypes.util


def _libzstd():
    """libzstd's one-shot ZSTD_decompress through ctypes, or None: per 100 KiB chunk it is ~30%
    faster than numcodecs' wrapper (no buffer-protocol checks in Python), and it reports the
    decompressed size, so a short chunk cannot pass unnoticed."""
    name = ctypes.util.find_library("zstd")
    if name is None:
        return None
    try:
        lib = ctypes.CDLL(name)
        fn, is_error, error_name = lib.ZSTD_decompress, lib.ZSTD_isError, lib.ZSTD_getErrorName
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_char_p, ctypes.c_size_t]
    fn.restype = ctypes.c_size_t
    is_error.argtypes, is_error.restype = [ctypes.c_size_t], ctypes.c_uint
    error_name.argtypes, error_name.restype = [ctypes.c_size_t], ctypes.c_char_p
    return fn, is_error, error_name


try:
    ZSTD = _libzstd()
except Exception:  # any trouble loading it: numcodecs instead
    ZSTD = None


def _liblz4():
    """liblz4's LZ4_decompress_safe through ctypes, or None (numcodecs.LZ4 then): it returns the
    decompressed size (negative for a malformed block) and never writes past its capacity."""
    name = ctypes.util.find_library("lz4")
    if name is None:
        return None
    try:
        fn = ctypes.CDLL(name).LZ4_decompress_safe
    except (OSError, AttributeError):
        return None
    # src, dst as addresses: the source starts 4 bytes into the stored chunk (after numcodecs' header)
    fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int, ctypes.c_int]
    fn.restype = ctypes.c_int
    return fn


try:
    LZ4 = _liblz4()
except Exception:  # any trouble loading it: numcodecs instead
    LZ4 = None


CODECS = ("lz4", "zstd")
# the inner-chunk codec entry each of our codecs is recorded as (zarr-python reads both)
INNER_NAME = {"zstd": "zstd", "lz4": "numcodecs.lz4"}


def zstd_content_size(frame: bytes | memoryview) -> int | None:
    """The decompressed size a zstd frame header declares (RFC 8878 3.1.1.1), None if it has none."""
    if len(frame) < 6 or bytes(frame[:4]) != b"\x28\xb5\x2f\xfd":
        return None
    fhd = frame[4]
    fcs_flag, single = fhd >> 6, (fhd >> 5) & 1
    pos = 5 + (0 if single else 1) + (0, 1, 2, 4)[fhd & 3]
    size = (1 if single else 0, 2, 4, 8)[fcs_flag]
    if size == 0 or len(frame) < pos + size:
        return None
    v = int.from_bytes(frame[pos:pos + size], "little")
    return v + 256 if size == 2 else v


def ctypes_addr(b: bytes) -> int:
    """The address of a bytes object's data (the caller keeps the object alive)."""
    return ctypes.cast(ctypes.c_char_p(b), ctypes.c_void_p).value
