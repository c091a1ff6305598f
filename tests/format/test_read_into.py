"""LocalDataset.read_into / text_codes give what steps gives; the chunk cache's buffer reuse and
both zstd decoders (libzstd through ctypes, numcodecs) read the same values."""
import numpy as np
import pytest

import ldd_data
from ldd_data import DatasetError, TrajectoryWriter
from ldd_data.format import zarr_shard
from tests.conftest import ALL_FIELDS, make_episode


@pytest.fixture(scope="module")
def ds_path(tmp_path_factory):
    rng = np.random.default_rng(5)
    out = tmp_path_factory.mktemp("ri") / "ds"
    with TrajectoryWriter(out, fields=ALL_FIELDS, shard_bytes=60_000) as w:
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


@pytest.mark.parametrize("decoder", ["libzstd", "numcodecs"])
def test_small_chunk_cache_and_both_decoders(ds_path, monkeypatch, decoder):
    if decoder == "numcodecs":
        monkeypatch.setattr(zarr_shard, "_ZSTD", None)
    elif zarr_shard._ZSTD is None:
        pytest.skip("no libzstd here")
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


def test_short_chunk_is_named(tmp_path, monkeypatch):
    """A chunk whose crc passes but that decompresses short (a broken writer) is an error with
    either decoder, not a half-filled buffer."""
    import google_crc32c
    from numcodecs import Zstd
    data = np.arange(2 * 50, dtype=np.int16).reshape(2, 50)
    zarr_shard.write_array(tmp_path / "a", data, chunk_frames=1)
    blob = bytes(Zstd().encode(np.zeros(49, np.int16)))  # one value short
    blob += google_crc32c.value(blob).to_bytes(4, "little")
    for zstd in (zarr_shard._ZSTD, None):
        monkeypatch.setattr(zarr_shard, "_ZSTD", zstd)
        a = zarr_shard.open_fast(tmp_path / "a")
        np.testing.assert_array_equal(a[0:2], data)
        a._cache.clear()
        with monkeypatch.context() as m:
            m.setattr(zarr_shard.os, "pread", lambda fd, n, off: blob)
            with pytest.raises(DatasetError, match="chunk 0 decompresses to 98 bytes, expected 100"):
                a[0:1]
        a.close()
