"""LocalDataset.read_into / text_codes give what steps gives; the chunk cache's buffer reuse and
both decoders of each codec (libzstd / liblz4 through ctypes, numcodecs) read the same values."""
import numpy as np
import pytest

import ldd_data
from ldd_data import DatasetError, TrajectoryWriter
from ldd_data.format import chunk_codecs, zarr_read, zarr_write
from tests.conftest import ALL_FIELDS, make_episode


@pytest.fixture(scope="module", params=["blosc", "lz4", "zstd"])
def ds_path(tmp_path_factory, request):
    rng = np.random.default_rng(5)
    out = tmp_path_factory.mktemp("ri") / "ds"
    with TrajectoryWriter(out, fields=ALL_FIELDS, shard_bytes=60_000, codec=request.param) as w:
        for n in (5, 70, 1, 140, 33, 69):
            w.add_episode(make_episode(rng, n))
    return out


def _windows(ds, rng, k=40):
    n = ds.num_steps
    yield 0, n
    for _ in range(k):
        a = int(rng.integers(0, n))
        yield a, int(rng.integers(a, min(n, a + 150) + 1))


def test_read_into_and_text_codes_equal_steps(ds_path):
    ds = ldd_data.open(ds_path)
    assert len(ds.shards) > 1
    ref_ds = ldd_data.open(ds_path)
    rng = np.random.default_rng(0)
    names = ["tty_chars", "symbols", "cursor", "hp", "value", "episode_id", "t", "done", "reward"]
    for a, b in _windows(ds, rng):
        ref = ref_ds.steps(a, b)
        out = {n: np.zeros((b - a, *np.shape(ref[n])[1:]), np.asarray(ref[n]).dtype) for n in names}
        out["message"] = np.zeros(b - a, np.int32)
        ds.read_into(a, b, out)
        for n in names:
            np.testing.assert_array_equal(out[n], ref[n], err_msg=n)
        values = ds.text_values("message")
        assert [None if c < 0 else values[c] for c in out["message"]] == ref["message"]
        np.testing.assert_array_equal(ds.text_codes(a, b, "message"), out["message"])
    # one id per distinct string, nulls -1
    vals = ds.text_values("message")
    assert len(vals) == len(set(vals)) and None not in vals
    with pytest.raises(KeyError):
        ds.read_into(0, 1, {"nope": np.zeros(1)})
    with pytest.raises(IndexError):
        ds.read_into(0, ds.num_steps + 1, {"hp": np.zeros(ds.num_steps + 1)})


def test_base_read_into_matches_local(ds_path):
    """The generic Dataset.read_into (via steps) gives what the local one gives."""
    local = ldd_data.open(ds_path)
    generic = ldd_data.open(ds_path)
    generic.read_into = ldd_data.Dataset.read_into.__get__(generic)
    generic.text_codes = ldd_data.Dataset.text_codes.__get__(generic)
    a, b = 3, local.num_steps - 4
    outs = []
    for d in (local, generic):
        o = {"tty_chars": np.zeros((b - a, 24, 80), np.uint8), "hp": np.zeros(b - a, np.int32),
             "message": np.zeros(b - a, np.int32), "t": np.zeros(b - a, np.int64)}
        d.read_into(a, b, o)
        o["message"] = [None if c < 0 else d.text_values("message")[c] for c in o["message"]]
        outs.append(o)
    for n in outs[0]:
        np.testing.assert_array_equal(np.asarray(outs[0][n], object), np.asarray(outs[1][n], object))


def use_decoder(monkeypatch, decoder: str) -> None:
    """"lib": libzstd / liblz4 through ctypes (skip when missing); "numcodecs": its codecs."""
    if decoder == "numcodecs":
        monkeypatch.setattr(chunk_codecs, "ZSTD", None)
        monkeypatch.setattr(chunk_codecs, "LZ4", None)
    elif chunk_codecs.ZSTD is None or chunk_codecs.LZ4 is None:
        pytest.skip("no libzstd or liblz4 here")


@pytest.mark.parametrize("decoder", ["lib", "numcodecs"])
def test_small_chunk_cache_and_both_decoders(ds_path, monkeypatch, decoder):
    use_decoder(monkeypatch, decoder)
    ds = ldd_data.open(ds_path)
    ds.set_chunk_cache(1)  # every new chunk reuses the evicted one's buffer
    rng = np.random.default_rng(1)
    for k, sh in enumerate(ds.shards):
        fast, ref = ds.array(k, "tty_chars"), ds.array(k, "tty_chars", fast=False)
        for _ in range(30):
            a = int(rng.integers(0, sh["steps"]))
            b = int(rng.integers(a, sh["steps"] + 1))
            np.testing.assert_array_equal(fast[a:b], ref[a:b])
        assert len(fast._cache) <= 1


@pytest.mark.parametrize("codec, lie", [("zstd", False), ("lz4", False), ("lz4", True)])
def test_short_chunk_is_named(tmp_path, monkeypatch, codec, lie):
    """A chunk whose crc passes but that decompresses short (a broken writer) is an error with
    either decoder, not a half-filled buffer; for lz4 also when its size header claims a whole chunk
    (``lie``)."""
    import google_crc32c
    from numcodecs import LZ4, Zstd
    data = np.arange(2 * 50, dtype=np.int16).reshape(2, 50)
    zarr_write.write_array(tmp_path / "a", data, chunk_frames=1, codec=codec)
    blob = bytes((Zstd() if codec == "zstd" else LZ4()).encode(np.zeros(49, np.int16)))  # one value short
    if lie:
        blob = (100).to_bytes(4, "little") + blob[4:]
    blob += google_crc32c.value(blob).to_bytes(4, "little")
    for zstd, lz4 in ((chunk_codecs.ZSTD, chunk_codecs.LZ4), (None, None)):
        monkeypatch.setattr(chunk_codecs, "ZSTD", zstd)
        monkeypatch.setattr(chunk_codecs, "LZ4", lz4)
        a = zarr_read.open_fast(tmp_path / "a")
        np.testing.assert_array_equal(a[0:2], data)
        a._cache.clear()
        with monkeypatch.context() as m:
            m.setattr(zarr_read.os, "pread", lambda fd, n, off: blob)
            with pytest.raises(DatasetError, match=f"{a.file}: chunk 0 "
                               + ("does not decompress" if lie and lz4 is None else
                                  "decompresses to 98 bytes, expected 100")):
                a[0:1]
        a.close()


def _pending(ds):
    return sum(len(getattr(a, "_pending", ())) for a in ds._arrays.values())


@pytest.mark.parametrize("threads", [1, 2])
def test_decode_ahead_reads_the_same(ds_path, threads):
    """Chunks decoded ahead on other threads read exactly what serial decoding reads, across
    shards, with a cache small enough that pending and cached chunks change places often."""
    serial, par = ldd_data.open(ds_path), ldd_data.open(ds_path)
    par.set_decode_threads(threads)
    for d in (serial, par):
        d.set_chunk_cache(2)
    names = ["tty_chars", "symbols", "cursor", "hp", "message"]
    spans = list(_windows(serial, np.random.default_rng(3), k=60))
    used = 0
    for j, (a, b) in enumerate(spans):
        par.decode_ahead(spans[j:j + 2], names)  # this read's chunks and the next one's
        used += _pending(par)
        outs = []
        for d in (serial, par):
            o = {"tty_chars": np.zeros((b - a, 24, 80), np.uint8),
                 "symbols": np.zeros((b - a, 3, 4, 2), np.int16),
                 "cursor": np.zeros((b - a, 2), np.int16), "hp": np.zeros(b - a, np.int32),
                 "message": np.zeros(b - a, np.int32)}
            d.read_into(a, b, o)
            outs.append(o)
        for n in names:
            np.testing.assert_array_equal(outs[0][n], outs[1][n], err_msg=n)
    assert used > 0
    off = ldd_data.open(ds_path)  # off (the default): a hint that does nothing
    off.decode_ahead([(0, off.num_steps)], names)
    assert _pending(off) == 0


def corrupt_chunk(shard, off: int, n: int, how: str) -> None:
    """Break the stored chunk at ``off`` (``n`` bytes with its crc tail): "crc" flips a byte (its
    crc32c check fails, found when it is read); "zstd" (any codec, named so for old callers) breaks
    the compressed data and fixes the crc (found only by decompressing it, on a decode thread when
    decoded ahead): a zstd frame's magic; a Blosc frame's compressed-size field (its blocks may be
    stored as is, where any bytes decode; a frame whose header disagrees with its length never does);
    or an lz4 block (after its size header) made of 0xff bytes, a literal run longer than the block."""
    import google_crc32c
    raw = bytearray(shard.read_bytes())
    if how == "crc":
        raw[off + 20] ^= 0x40
    elif bytes(raw[off:off + 4]) == b"\x28\xb5\x2f\xfd":
        raw[off] ^= 0x40
    elif raw[off] == 2 and raw[off + 2] >> 5 == 1:  # a Blosc frame (LZ4 inside)
        nbytes, first = (int.from_bytes(raw[off + i:off + i + 4], "little") for i in (4, 20))
        if raw[off + 2] & 0x02 or first == nbytes:   # stored as is: any bytes decode
            size = int.from_bytes(raw[off + 12:off + 16], "little")
            raw[off + 12:off + 16] = (size + 1).to_bytes(4, "little")
        else:                                        # one LZ4 block: after its headers
            raw[off + 24:off + n - 4] = b"\xff" * (n - 28)
    else:
        raw[off + 4:off + n - 4] = b"\xff" * (n - 8)
    if how != "crc":
        raw[off + n - 4:off + n] = google_crc32c.value(bytes(raw[off:off + n - 4])).to_bytes(4, "little")
    shard.write_bytes(bytes(raw))


@pytest.mark.parametrize("how, decoder", [("crc", "lib"), ("zstd", "lib"), ("zstd", "numcodecs")])
def test_decode_ahead_error_reaches_the_reader(ds_path, tmp_path, monkeypatch, how, decoder):
    """A corrupt chunk decoded ahead: nothing is raised by decode_ahead, reads of other chunks
    work, and the read that reaches it raises the error naming the file (again on a second try,
    decoded serially then)."""
    import shutil
    use_decoder(monkeypatch, decoder)
    p = tmp_path / "ds"
    shutil.copytree(ds_path, p)
    a = ldd_data.open(p).array(0, "tty_chars")
    a._open()
    assert a._index.shape[0] >= 2
    (off, n), shard = (int(v) for v in a._index[1]), a.file
    a.close()
    corrupt_chunk(shard, off, n, how)
    ds = ldd_data.open(p)
    ds.set_decode_threads(2)
    c = ds.array(0, "tty_chars").chunk
    ds.decode_ahead([(0, 2 * c)], ["tty_chars"])
    assert 1 in ds.array(0, "tty_chars")._pending
    out = np.zeros((c, 24, 80), np.uint8)
    ds.read_into(0, c, {"tty_chars": out})
    msg = "fails its crc32c check" if how == "crc" else "does not decompress"
    for _ in range(2):
        with pytest.raises(DatasetError, match=rf"arrays.zarr/tty_chars/c/0/0/0: chunk 1 {msg}"):
            ds.read_into(c, c + 1, {"tty_chars": out[:1]})
