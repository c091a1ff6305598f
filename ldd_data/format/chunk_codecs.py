"""The chunk codecs of our Zarr arrays, and the C libraries that decode them fastest.

Which codecs a dataset may hold (``CODECS``), how each is recorded in ``zarr.json``
(``inner_codec``, ``codec_of``), and how a Blosc frame breaks into the LZ4 blocks our reader
decodes (``blosc_streams``, ``unshuffle``). libzstd and liblz4 are loaded here once, through ctypes
(``ZSTD``, ``LZ4``; None when a library is missing, and numcodecs decodes instead). Split from the
array reader so that the reader and the decode threads (``decode_threads``) use one loaded copy,
and tests switch decoders in one place (``monkeypatch.setattr(chunk_codecs, "ZSTD", None)``).
"""
from __future__ import annotations

import ctypes
import ctypes.util
import struct

import numpy as np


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


# The codecs a dataset's dense arrays may hold, by our short names. "blosc" (Blosc around LZ4
# blocks) and "zstd" are in the Zarr v3 core specification, so any Zarr v3 implementation reads
# them; "lz4" (zarr-python's "numcodecs.lz4") is what format 1.1 wrote by default: still read,
# and written only when asked for by name (tests make 1.1-style data with it), never by --codec.
CODECS = ("blosc", "zstd", "lz4")
WRITE_CODECS = ("blosc", "zstd")  # what `ldd-data ingest --codec` offers: spec codecs only
DEFAULT_CODEC = "blosc"
# c-blosc's LZ4 acceleration is 10 - clevel: 9 is acceleration 1 (the strongest LZ4 proper), and it
# makes one Blosc block of a 128 KiB chunk; lower levels compress less and decode no faster.
BLOSC_CLEVEL = 9
BLOSC_SHUFFLE = {"noshuffle": 0, "shuffle": 1}  # the filters our decoder undoes (bitshuffle: numcodecs)


def blosc_shuffle(dtype) -> str:
    """The filter we write: byte shuffle for multi-byte types (it groups the bytes of equal rank,
    which LZ4 then finds runs in); none for one-byte types, where Blosc's shuffle changes nothing.
    Bitshuffle compresses tty colours ~1.5x better but decodes ~6x slower and tty chars ~2.5x worse."""
    return "shuffle" if dtype.itemsize > 1 else "noshuffle"


def inner_codec(codec: str, dtype, level: int = 3) -> dict:
    """The inner-chunk codec entry of ``zarr.json`` for ``codec`` on arrays of ``dtype`` (``level``
    is zstd's)."""
    if codec == "blosc":
        return {"name": "blosc", "configuration": {"cname": "lz4", "clevel": BLOSC_CLEVEL,
                                                   "shuffle": blosc_shuffle(dtype),
                                                   "typesize": dtype.itemsize, "blocksize": 0}}
    if codec == "zstd":
        return {"name": "zstd", "configuration": {"level": level, "checksum": False}}
    if codec == "lz4":
        return {"name": "numcodecs.lz4", "configuration": {"acceleration": 1}}
    raise ValueError(f"codec {codec!r}: not one of {', '.join(CODECS)}")


def codec_of(entry: dict, dtype) -> str | None:
    """Which of our codecs an inner-chunk entry of ``zarr.json`` is, when our reader decodes it
    (None: zarr-python reads the array): blosc only around LZ4, unshuffled or byte-shuffled with
    the array's item size; zstd without its checksum."""
    name, cfg = entry.get("name"), entry.get("configuration") or {}
    if name == "zstd" and not cfg.get("checksum", False):
        return "zstd"
    if name == "numcodecs.lz4":
        return "lz4"
    if (name == "blosc" and cfg.get("cname") == "lz4" and cfg.get("shuffle") in BLOSC_SHUFFLE
            and cfg.get("typesize", dtype.itemsize) == dtype.itemsize):
        return "blosc"
    return None


class BloscUnsupported(ValueError):
    """A Blosc frame our decoder leaves to the reference one (numcodecs): another compressor than
    LZ4, bitshuffle, or a header version it does not know."""


_BLOSC_HEADER = struct.Struct("<BBBBIII")


def _malformed(why: str) -> ValueError:
    return ValueError(f"does not decompress (a malformed Blosc frame: {why})")


def blosc_single(frame, end: int, nbytes: int) -> int | None:
    """The length of the one LZ4 stream (at offset 24) of the Blosc frame ``frame[:end]`` when it is
    the frame our writer makes of a ~128 KiB chunk of one-byte values (one block, one stream, nothing
    to unshuffle) and decodes to ``nbytes``; else None, and ``blosc_streams`` reads it. A read's
    fast path: one header unpack, no lists."""
    if end < 24:
        return None
    version, _, flags, typesize, size, blocksize, ctbytes = _BLOSC_HEADER.unpack_from(frame)
    if (version not in (1, 2) or flags & 0xEE != 0x20 or size != nbytes or blocksize != nbytes
            or ctbytes != end or (typesize != 1 and not (flags & 0x10 and not flags & 0x01))):
        return None  # (0xEE: lz4, and neither stored as is, bitshuffled nor reserved bits)
    start, clen = struct.unpack_from("<ii", frame, 16)
    return clen if start == 20 and clen == end - 24 and clen != nbytes else None


def blosc_streams(frame, end: int, nbytes: int) -> tuple[list[tuple[int, int, int, int]], int, int]:
    """The LZ4 streams of the Blosc frame ``frame[:end]`` (format 2, c-blosc 1.x), which must decode
    to ``nbytes`` bytes: rows ``(src offset, src length, dst offset, dst length)``, the type size to
    unshuffle by (1: the streams decode to the data itself) and the block size. A stream whose
    source is as long as its output is stored as is (Blosc's own rule). Raises ``BloscUnsupported``
    for a frame to hand to the reference decoder, ValueError for one that is malformed (its
    message reads on from "chunk N ").

    Layout (c-blosc's README_HEADER and blosc_d): a 16-byte header (version, LZ4 format version,
    flags, type size, then nbytes, block size, compressed size as little-endian uint32); unless
    flag 0x02 says the data follows the header as is, one int32 start offset per block; each block
    is 1 stream, or one per byte of the type when it was split (flag 0x10 clear, type size <= 16,
    at least 128 elements, not the last partial block), each an int32 length and its LZ4 block."""
    if end < 16:
        raise ValueError(f"does not decompress (not a Blosc frame: {end} bytes, shorter than its header)")
    version, _, flags, typesize, size, blocksize, ctbytes = _BLOSC_HEADER.unpack_from(frame)
    if version not in (1, 2) or flags & 0x08 or flags >> 5 != 1 or flags & 0x04:
        raise BloscUnsupported(f"version {version}, flags {flags:#04x}")
    if size != nbytes:
        raise ValueError(f"decompresses to {size} bytes, expected {nbytes}")
    if ctbytes != end:
        raise _malformed(f"its header says {ctbytes} bytes, it has {end}")
    if flags & 0x02:  # stored as is
        if ctbytes != nbytes + 16:
            raise _malformed("stored as is, of the wrong length")
        return [(16, nbytes, 0, nbytes)], 1, max(blocksize, 1)
    if not 0 < blocksize <= nbytes or typesize <= 0:
        raise _malformed(f"block size {blocksize}, type size {typesize}")
    nblocks = -(-nbytes // blocksize)
    if 16 + 4 * nblocks > end:
        raise _malformed(f"{nblocks} block offsets do not fit")
    starts = struct.unpack_from(f"<{nblocks}i", frame, 16)
    split = not flags & 0x10
    leftover = nbytes % blocksize
    rows = []
    for j, pos in enumerate(starts):
        partial = bool(leftover) and j == nblocks - 1  # never split (c-blosc's leftoverblock)
        bsize = leftover if partial else blocksize
        n = typesize if split and not partial and typesize <= 16 and bsize // typesize >= 128 else 1
        if bsize % n:
            raise _malformed(f"block {j} of {bsize} bytes does not split in {n}")
        dst = j * blocksize
        for _ in range(n):
            if pos < 16 or pos + 4 > end:
                raise _malformed(f"block {j} starts outside it")
            (clen,) = struct.unpack_from("<i", frame, pos)
            pos += 4
            if clen < 0 or clen > end - pos:
                raise _malformed(f"block {j} runs past its end")
            rows.append((pos, clen, dst, bsize // n))
            pos += clen
            dst += bsize // n
    return rows, typesize if flags & 0x01 and typesize > 1 else 1, blocksize


def unshuffle(src: np.ndarray, dst: np.ndarray, typesize: int, blocksize: int) -> None:
    """Undo Blosc's byte shuffle of ``src`` into ``dst`` (flat uint8, same length), block by block:
    byte ``k`` of element ``i`` was stored at ``k * elements + i``; the bytes past the last whole
    element of a block were stored as they are."""
    n = src.shape[0]
    for start in range(0, n, blocksize):
        b = min(blocksize, n - start)
        q = b // typesize
        dst[start:start + q * typesize].reshape(q, typesize)[:] = \
            src[start:start + q * typesize].reshape(typesize, q).T
        dst[start + q * typesize:start + b] = src[start + q * typesize:start + b]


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
