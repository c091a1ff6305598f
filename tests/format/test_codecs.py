"""The dense arrays' chunk codecs (lz4, the default, and zstd): every dtype round trips through our
writer and both readers, zarr-python reads what we write, corrupt chunks are named, a dataset may
mix codecs (absorb, resume), and 1.0 datasets (zstd, written by ldd before lz4) still open."""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import ldd_data
from ldd_data import DatasetError, TrajectoryWriter, WriterError
from ldd_data.format import zarr_read, zarr_write
from ldd_data.format.schema import NUMERIC_DTYPES
from ldd_data.validate import validate
from tests.conftest import ALL_FIELDS, make_episode
from tests.format.test_read_into import corrupt_chunk, use_decoder
from tests.format.test_roundtrip import assert_episode_equal

V1_0 = Path(__file__).parent / "data" / "v1.0-zstd"  # written by ldd at format 1.0 (see _v1_0_episodes)
pytestmark = pytest.mark.filterwarnings("ignore:Numcodecs codecs are not in the Zarr version 3")


def _zarr_python(path: Path):
    import zarr
    return zarr.open_array(store=zarr.storage.LocalStore(path.parent, read_only=True), path=path.name,
                           zarr_format=3, mode="r")


def _values(dtype: str, shape: tuple, rng) -> np.ndarray:
    if dtype == "bool":
        return rng.integers(0, 2, shape).astype(bool)
    if dtype.startswith("float"):
        return (rng.standard_normal(shape) * 100).astype(dtype)
    info = np.iinfo(dtype)
    return rng.integers(max(info.min, -1000), min(info.max, 1000), shape, endpoint=True).astype(dtype)


@pytest.mark.parametrize("codec", ["lz4", "zstd"])
@pytest.mark.parametrize("dtype", NUMERIC_DTYPES)
def test_every_dtype_round_trips_and_zarr_python_agrees(tmp_path, codec, dtype, monkeypatch):
    rng = np.random.default_rng(len(dtype))
    for shape, chunk in (((1,), 1), ((67,), 10), ((50, 3), 7), ((21, 24, 80), 4), ((9, 3, 4, 2), 9)):
        data = _values(dtype, shape, rng)
        path = tmp_path / f"a{len(shape)}"
        zarr_write.write_array(path, data, chunk, codec=codec)
        inner = json.loads((path / "zarr.json").read_text())["codecs"][0]["configuration"]["codecs"]
        assert inner[1] == ({"name": "numcodecs.lz4", "configuration": {"acceleration": 1}} if codec == "lz4"
                            else {"name": "zstd", "configuration": {"level": 3, "checksum": False}})
        np.testing.assert_array_equal(_zarr_python(path)[:], data)
        for decoder in ("lib", "numcodecs"):
            with monkeypatch.context() as m:
                use_decoder(m, decoder)
                a = zarr_read.open_fast(path)
                assert a is not None and a.codec == codec
                np.testing.assert_array_equal(a[0:shape[0]], data)
                np.testing.assert_array_equal(a[shape[0] // 3:shape[0] - 1], data[shape[0] // 3:shape[0] - 1])
                a.close()


def test_lz4_chunks_are_numcodecs_lz4(tmp_path):
    """Each stored chunk is numcodecs' LZ4 payload (a 4-byte little-endian size, then the block)
    followed by its crc32c, so numcodecs decodes it alone."""
    from numcodecs import LZ4
    data = np.arange(3 * 100, dtype=np.int32).reshape(3, 100) % 7
    zarr_write.write_array(tmp_path / "a", data, 2, codec="lz4")
    a = zarr_read.open_fast(tmp_path / "a")
    a._open()
    raw = a._raw(0)
    assert int.from_bytes(raw[:4], "little") == 2 * 100 * 4
    np.testing.assert_array_equal(np.frombuffer(LZ4().decode(raw[:-4]), np.int32).reshape(2, 100), data[:2])
    a.close()
    with pytest.raises(ValueError, match="codec 'snappy'"):
        zarr_write.write_array(tmp_path / "b", data, 2, codec="snappy")
    with pytest.raises(WriterError, match="codec 'snappy'"):
        TrajectoryWriter(tmp_path / "ds", fields=ALL_FIELDS, codec="snappy")


@pytest.mark.parametrize("decoder", ["lib", "numcodecs"])
@pytest.mark.parametrize("threads", [0, 2])
def test_corrupt_lz4_chunk_is_named(tmp_path, rng, monkeypatch, decoder, threads):
    use_decoder(monkeypatch, decoder)
    p = tmp_path / "ds"
    with TrajectoryWriter(p, fields=ALL_FIELDS, codec="lz4") as w:
        w.add_episode(make_episode(rng, 200))
    a = ldd_data.open(p).array(0, "tty_chars")
    a._open()
    (off, n), shard = (int(v) for v in a._index[1]), a.file
    c = a.chunk
    a.close()
    corrupt_chunk(shard, off, n, "zstd")  # the lz4 block, crc fixed
    ds = ldd_data.open(p)
    ds.set_decode_threads(threads)
    ds.decode_ahead([(0, 2 * c)], ["tty_chars"])
    out = np.zeros((c, 24, 80), np.uint8)
    ds.read_into(0, c, {"tty_chars": out})
    with pytest.raises(DatasetError,
                       match=r"arrays.zarr/tty_chars/c/0/0/0: chunk 1 does not decompress") as e:
        ds.read_into(c, c + 1, {"tty_chars": out[:1]})
    assert str(shard) in str(e.value)
    # a size header that disagrees with the chunk shape (crc fixed): named too
    import google_crc32c
    raw = bytearray(shard.read_bytes())
    raw[off:off + 4] = (c * 24 * 80 + 1).to_bytes(4, "little")
    raw[off + n - 4:off + n] = google_crc32c.value(bytes(raw[off:off + n - 4])).to_bytes(4, "little")
    shard.write_bytes(bytes(raw))
    with pytest.raises(DatasetError, match=rf"chunk 1 decompresses to {c * 24 * 80 + 1} bytes, expected"):
        ldd_data.open(p).read_into(c, c + 1, {"tty_chars": out[:1]})


def _codecs(ds) -> list[str]:
    return [ds.array(k, "tty_chars").codec for k in range(len(ds.shards))]


def _same_reads(path, eps):
    ds = ldd_data.open(path)
    for eid, e in enumerate(eps):
        assert_episode_equal(e, ds.episode(eid))
    # decoded ahead on threads (runs of both codecs at once) reads what serial reading reads
    serial, par = ldd_data.open(path), ldd_data.open(path)
    par.set_decode_threads(2)
    names = ["tty_chars", "symbols", "cursor"]
    for a, b in ((0, serial.num_steps), (3, serial.num_steps - 2)):
        par.decode_ahead([(a, b)], names)
        outs = []
        for d in (serial, par):
            o = {"tty_chars": np.zeros((b - a, 24, 80), np.uint8),
                 "symbols": np.zeros((b - a, 3, 4, 2), np.int16), "cursor": np.zeros((b - a, 2), np.int16)}
            d.read_into(a, b, o)
            outs.append(o)
        for n in names:
            np.testing.assert_array_equal(outs[0][n], outs[1][n], err_msg=n)
    rep = validate(path)
    assert rep.ok and not rep.warnings, rep.problems
    return ds


def test_absorb_and_resume_mix_codecs(tmp_path, rng):
    zeps = [make_episode(rng, n) for n in (30, 4)]
    leps = [make_episode(rng, n) for n in (20, 9)]
    more = [make_episode(rng, 11)]
    with TrajectoryWriter(tmp_path / "z", fields=ALL_FIELDS, shard_bytes=40_000, codec="zstd") as w:
        for i, e in enumerate(zeps):
            with w.source("z" * 63 + str(i), path=f"z/{i}"):
                w.add_episode(e)
    with TrajectoryWriter(tmp_path / "main", fields=ALL_FIELDS, shard_bytes=40_000) as w:
        assert w.codec == "lz4"
        for e in leps:
            w.add_episode(e)
        w.commit()
        w.absorb(tmp_path / "z")
    with TrajectoryWriter(tmp_path / "main", codec="zstd") as w:  # resumed with the other codec
        w.add_episode(more[0])
    ds = _same_reads(tmp_path / "main", leps + zeps + more)
    codecs = _codecs(ds)
    assert codecs[0] == "lz4" and codecs[-1] == "zstd" and "zstd" in codecs[1:-1]
    assert ds.manifest["format_version"] == ldd_data.FORMAT_VERSION == "1.1"


def _v1_0_episodes():
    """What the 1.0 dataset in data/v1.0-zstd holds: it was written (by ldd before lz4, at its
    defaults: zstd) with TrajectoryWriter(out, fields=ALL_FIELDS, shard_bytes=20_000) from these."""
    rng = np.random.default_rng(10)
    return [make_episode(rng, n) for n in (3, 9, 1)]


def test_format_1_0_zstd_dataset_still_opens(tmp_path, rng):
    ds = ldd_data.open(V1_0)
    assert ds.manifest["format_version"] == "1.0" and len(ds.shards) == 2
    assert set(_codecs(ds)) == {"zstd"}
    meta = json.loads((V1_0 / "shards/000000/arrays.zarr/tty_chars/zarr.json").read_text())
    assert meta["codecs"][0]["configuration"]["codecs"][1]["name"] == "zstd"
    eps = _v1_0_episodes()
    _same_reads(V1_0, eps)
    for k in range(len(ds.shards)):  # zarr-python agrees
        np.testing.assert_array_equal(ds.array(k, "tty_chars")[0:ds.shards[k]["steps"]],
                                      ds.array(k, "tty_chars", fast=False)[:])
    # resuming it with lz4: the new shards are lz4, the manifest says 1.1, everything reads
    p = tmp_path / "ds"
    shutil.copytree(V1_0, p)
    extra = make_episode(rng, 7)
    with TrajectoryWriter(p) as w:
        w.add_episode(extra)
    ds = _same_reads(p, eps + [extra])
    assert _codecs(ds) == ["zstd", "zstd", "lz4"] and ds.manifest["format_version"] == "1.1"
    # ... while one resumed with zstd stays a 1.0 dataset
    q = tmp_path / "dz"
    shutil.copytree(V1_0, q)
    with TrajectoryWriter(q, codec="zstd") as w:
        w.add_episode(extra)
    assert ldd_data.open(q).manifest["format_version"] == "1.0"
    _same_reads(q, eps + [extra])
