"""The dense arrays' chunk codecs (blosc around LZ4, the default; zstd; format 1.1's numcodecs.lz4,
still read): every dtype round trips through our writer and both readers, zarr-python reads what
we write, Blosc frames of every layout c-blosc makes decode as numcodecs decodes them, corrupt
chunks are named, a dataset may mix codecs (absorb, resume), and 1.0 and 1.1 datasets (written by
ldd at those versions) still open. TensorStore's reading is in test_zarr_interop.py."""
import json
import shutil
from pathlib import Path

import google_crc32c
import numpy as np
import pytest

import ldd_data
from ldd_data import DatasetError, TrajectoryWriter, WriterError
from ldd_data.format import chunk_codecs, decode_threads, zarr_read, zarr_write
from ldd_data.format.schema import NUMERIC_DTYPES
from ldd_data.validate import validate
from tests.conftest import ALL_FIELDS, make_episode
from tests.format.test_read_into import use_decoder
from tests.format.test_roundtrip import assert_episode_equal

DATA = Path(__file__).parent / "data"
V1_0 = DATA / "v1.0-zstd"  # written by ldd at format 1.0 (see _old_episodes)
V1_1 = DATA / "v1.1-lz4"   # written by ldd at format 1.1, at its defaults (numcodecs.lz4)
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


@pytest.mark.parametrize("codec", ["blosc", "zstd", "lz4"])
@pytest.mark.parametrize("dtype", NUMERIC_DTYPES)
def test_every_dtype_round_trips_and_zarr_python_agrees(tmp_path, codec, dtype, monkeypatch):
    rng = np.random.default_rng(len(dtype))
    for shape, chunk in (((1,), 1), ((67,), 10), ((50, 3), 7), ((21, 24, 80), 4), ((9, 3, 4, 2), 9),
                         ((300, 64), 300)):
        data = _values(dtype, shape, rng)
        path = tmp_path / f"a{len(shape)}"
        zarr_write.write_array(path, data, chunk, codec=codec)
        inner = json.loads((path / "zarr.json").read_text())["codecs"][0]["configuration"]["codecs"]
        want = {"blosc": {"name": "blosc", "configuration": {
                    "cname": "lz4", "clevel": 9, "shuffle": "shuffle" if data.itemsize > 1 else "noshuffle",
                    "typesize": data.itemsize, "blocksize": 0}},
                "zstd": {"name": "zstd", "configuration": {"level": 3, "checksum": False}},
                "lz4": {"name": "numcodecs.lz4", "configuration": {"acceleration": 1}}}[codec]
        assert inner[1] == want
        np.testing.assert_array_equal(_zarr_python(path)[:], data)
        for decoder in ("lib", "numcodecs"):
            with monkeypatch.context() as m:
                use_decoder(m, decoder)
                a = zarr_read.open_fast(path)
                assert a is not None and a.codec == codec
                np.testing.assert_array_equal(a[0:shape[0]], data)
                np.testing.assert_array_equal(a[shape[0] // 3:shape[0] - 1], data[shape[0] // 3:shape[0] - 1])
                a.close()


def test_stored_chunks_are_what_their_codec_entry_says(tmp_path):
    """A blosc chunk is a c-blosc frame (format 2, LZ4, byte-shuffled for multi-byte types), one
    block for a ~128 KiB tty chunk, that numcodecs' Blosc decodes alone; an lz4 chunk is
    numcodecs' LZ4 payload (a 4-byte little-endian size, then the block). Each ends in its crc32c."""
    from numcodecs import LZ4, Blosc
    tty = np.random.default_rng(0).integers(32, 40, (68, 24, 80)).astype(np.uint8)
    small = np.arange(3 * 100, dtype=np.int32).reshape(3, 100) % 7
    for name, data, chunk in (("tty", tty, 68), ("small", small, 2)):
        zarr_write.write_array(tmp_path / name, data, chunk)
        a = zarr_read.open_fast(tmp_path / name)
        a._open()
        raw = a._raw(0)
        assert google_crc32c.value(raw[:-4]) == int.from_bytes(raw[-4:], "little")
        version, flags, typesize = raw[0], raw[2], raw[3]
        assert version == 2 and flags >> 5 == 1 and typesize == data.itemsize
        assert bool(flags & 0x01) == (data.itemsize > 1) and not flags & 0x04
        streams, _, _ = chunk_codecs.blosc_streams(raw, len(raw) - 4, a._nbytes)
        assert len(streams) == (1 if name == "tty" else 4)  # int32: split into its 4 byte planes
        np.testing.assert_array_equal(np.frombuffer(Blosc().decode(raw[:-4]), data.dtype).reshape(
            a.chunk_shape), data[:chunk])
        a.close()
    zarr_write.write_array(tmp_path / "l", small, 2, codec="lz4")
    a = zarr_read.open_fast(tmp_path / "l")
    a._open()
    raw = a._raw(0)
    assert int.from_bytes(raw[:4], "little") == 2 * 100 * 4
    np.testing.assert_array_equal(np.frombuffer(LZ4().decode(raw[:-4]), np.int32).reshape(2, 100), small[:2])
    a.close()
    with pytest.raises(ValueError, match="codec 'snappy'"):
        zarr_write.write_array(tmp_path / "b", small, 2, codec="snappy")
    with pytest.raises(WriterError, match="codec 'snappy'"):
        TrajectoryWriter(tmp_path / "ds", fields=ALL_FIELDS, codec="snappy")


def _frames(rng):
    """(data, frame) for Blosc frames of every layout c-blosc writes: several blocks and a partial
    last one, blocks split into byte planes or not, byte-shuffled or not, stored as is (clevel 0 or
    incompressible data), and bitshuffled (left to numcodecs)."""
    from numcodecs import Blosc
    for dtype in ("uint8", "int16", "int32", "float64"):
        for n in (1, 7, 300, 5000):
            for clevel, shuffle, blocksize in ((9, 0, 0), (9, 1, 0), (5, 1, 256), (1, 0, 1000), (0, 1, 0),
                                               (9, 2, 0), (9, 1, 4096)):
                noise = dtype != "uint8" and clevel == 1
                data = (rng.integers(-(1 << 30), 1 << 30, n) if noise else rng.integers(0, 9, n))
                data = data.astype(dtype)
                yield data, bytes(Blosc("lz4", clevel, shuffle, blocksize).encode(data))


def test_blosc_frames_of_every_layout_decode_as_numcodecs_does(tmp_path, rng):
    """Our Blosc decoder (liblz4 serially, the Numba kernel or ctypes on a decode thread, and the
    numcodecs fallback) gives numcodecs' bytes for each frame layout, and uses every path it has."""
    from numcodecs import Blosc
    seen = {"blocks": 0, "split": 0, "stored": 0, "shuffled": 0, "numcodecs": 0}
    many = decode_threads._decode_many("lz4")
    for data, frame in _frames(rng):
        path = tmp_path / f"a{data.dtype}{data.shape[0]}"
        if not path.exists():
            zarr_write.write_array(path, np.zeros_like(data), data.shape[0])
        a = zarr_read.open_fast(path)
        raw = frame + google_crc32c.value(frame).to_bytes(4, "little")
        want = np.frombuffer(Blosc().decode(frame), data.dtype)
        np.testing.assert_array_equal(want, data)
        try:
            streams, typesize, blocksize = chunk_codecs.blosc_streams(raw, len(raw) - 4, data.nbytes)
            seen["blocks"] += blocksize < data.nbytes
            seen["split"] += len({d for _, _, d, _ in streams}) > -(-data.nbytes // blocksize)
            seen["stored"] += any(s == d for _, s, _, d in streams)
            seen["shuffled"] += typesize > 1
        except chunk_codecs.BloscUnsupported:
            seen["numcodecs"] += 1
        for decoder in ("lib", "numcodecs"):
            with pytest.MonkeyPatch.context() as m:
                use_decoder(m, decoder)
                buf = np.zeros_like(data)
                a._decode(0, buf, raw)
                np.testing.assert_array_equal(buf, data, err_msg=f"{decoder} {data.dtype} {len(frame)}")
        plan = a._rows(0, buf := np.zeros_like(data), raw)
        if plan is not None:  # what a decode thread does with it: the kernel, or the same calls in Python
            for kernel in ([many] if many is not None else []) + [None]:
                buf = np.zeros_like(data)
                rows, post = a._rows(0, buf, raw)
                if kernel is None:
                    a._decode_rows(0, buf, raw, rows, post)
                else:
                    res = np.zeros(len(rows), np.uint64)
                    kernel(np.array(rows, np.uint64).reshape(len(rows), 4), res)
                    for r, row in zip(res, rows):
                        a._check(0, int(r), row[1])
                    a._finish(post, buf)
                np.testing.assert_array_equal(buf, data)
        a.close()
    assert all(seen.values()), seen


def _set_chunk(shard: Path, off: int, n: int, body: bytes) -> None:
    """Replace the stored chunk at ``off`` (``n`` bytes with its crc) by ``body`` and its crc."""
    raw = bytearray(shard.read_bytes())
    assert len(body) == n - 4
    raw[off:off + n] = body + google_crc32c.value(body).to_bytes(4, "little")
    shard.write_bytes(bytes(raw))


@pytest.mark.parametrize("decoder", ["lib", "numcodecs"])
@pytest.mark.parametrize("threads", [0, 2])
def test_corrupt_blosc_chunk_is_named(tmp_path, rng, monkeypatch, decoder, threads):
    """A Blosc chunk whose crc passes but whose LZ4 block, sizes or offsets are broken (a broken
    writer) is an error naming the file and the chunk, serially and decoded ahead, with either
    decoder; never a half-filled buffer."""
    use_decoder(monkeypatch, decoder)
    p = tmp_path / "ds"
    e = make_episode(rng, 200)
    e.steps["tty_chars"] //= 200  # compressible (random bytes are stored as they are: nothing to break)
    with TrajectoryWriter(p, fields=ALL_FIELDS) as w:
        w.add_episode(e)
    a = ldd_data.open(p).array(0, "tty_chars")
    assert a.codec == "blosc"
    a._open()
    (off, n), shard, c = (int(v) for v in a._index[1]), a.file, a.chunk
    good = a._raw(1)[:-4]
    a.close()
    size = c * 24 * 80
    broken = {  # what each break does to the frame, and what the error says
        "lz4 block": (good[:24] + b"\xff" * (len(good) - 24), "does not decompress"),
        "nbytes": (good[:4] + (size + 1).to_bytes(4, "little") + good[8:],
                   rf"decompresses to {size + 1} bytes, expected {size}"),
        "block offset": (good[:16] + (len(good) + 9).to_bytes(4, "little") + good[20:],
                         "does not decompress"),
    }
    out = np.zeros((c, 24, 80), np.uint8)
    for what, (body, msg) in broken.items():
        if decoder == "numcodecs" and what == "block offset":
            continue  # c-blosc's own message differs; it raises too (checked by the lib decoder's run)
        _set_chunk(shard, off, n, body)
        ds = ldd_data.open(p)
        ds.set_decode_threads(threads)
        ds.decode_ahead([(0, 2 * c)], ["tty_chars"])
        ds.read_into(0, c, {"tty_chars": out})
        for _ in range(2):  # again: decoded serially the second time
            with pytest.raises(DatasetError, match=rf"arrays.zarr/tty_chars/c/0/0/0: chunk 1 {msg}") as e:
                ds.read_into(c, c + 1, {"tty_chars": out[:1]})
            assert str(shard) in str(e.value), what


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
    good = a._raw(1)[:-4]
    a.close()
    _set_chunk(shard, off, n, good[:4] + b"\xff" * (n - 8))  # the lz4 block: a literal run past its end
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
    _set_chunk(shard, off, n, (c * 24 * 80 + 1).to_bytes(4, "little") + good[4:])
    with pytest.raises(DatasetError, match=rf"chunk 1 decompresses to {c * 24 * 80 + 1} bytes, expected"):
        ldd_data.open(p).read_into(c, c + 1, {"tty_chars": out[:1]})


def _codecs(ds) -> list[str]:
    return [ds.array(k, "tty_chars").codec for k in range(len(ds.shards))]


def _same_reads(path, eps):
    ds = ldd_data.open(path)
    for eid, e in enumerate(eps):
        assert_episode_equal(e, ds.episode(eid))
    # decoded ahead on threads (runs of every codec at once) reads what serial reading reads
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
    beps = [make_episode(rng, n) for n in (20, 9)]
    more = [make_episode(rng, 11), make_episode(rng, 6)]
    with TrajectoryWriter(tmp_path / "z", fields=ALL_FIELDS, shard_bytes=40_000, codec="zstd") as w:
        for i, e in enumerate(zeps):
            with w.source("z" * 63 + str(i), path=f"z/{i}"):
                w.add_episode(e)
    assert ldd_data.open(tmp_path / "z").manifest["format_version"] == ldd_data.FORMAT_VERSION
    with TrajectoryWriter(tmp_path / "main", fields=ALL_FIELDS, shard_bytes=40_000) as w:
        assert w.codec == "blosc"
        for e in beps:
            w.add_episode(e)
        w.commit()
        w.absorb(tmp_path / "z")
    with TrajectoryWriter(tmp_path / "main", codec="zstd") as w:  # resumed with another codec
        w.add_episode(more[0])
    with TrajectoryWriter(tmp_path / "main", codec="lz4") as w:  # and with the legacy one
        w.add_episode(more[1])
    ds = _same_reads(tmp_path / "main", beps + zeps + more)
    codecs = _codecs(ds)
    assert codecs[0] == "blosc" and codecs[-2:] == ["zstd", "lz4"] and "zstd" in codecs[1:-2]
    assert ds.manifest["format_version"] == ldd_data.FORMAT_VERSION == "1.4"


def _old_episodes(seed: int):
    """What the datasets in data/ hold: each was written by ldd at its format version (1.0: seed 10,
    1.1: seed 11), at its defaults (1.0: zstd, 1.1: numcodecs.lz4), with
    TrajectoryWriter(out, fields=ALL_FIELDS, shard_bytes=20_000) from these."""
    rng = np.random.default_rng(seed)
    return [make_episode(rng, n) for n in (3, 9, 1)]


@pytest.mark.parametrize("path, version, codec, seed", [(V1_0, "1.0", "zstd", 10), (V1_1, "1.1", "lz4", 11)])
def test_old_format_datasets_still_open(tmp_path, rng, path, version, codec, seed):
    ds = ldd_data.open(path)
    assert ds.manifest["format_version"] == version and len(ds.shards) == 2
    assert set(_codecs(ds)) == {codec}
    meta = json.loads((path / "shards/000000/arrays.zarr/tty_chars/zarr.json").read_text())
    assert meta["codecs"][0]["configuration"]["codecs"][1]["name"] == chunk_codecs.inner_codec(
        codec, np.dtype("uint8"))["name"]
    eps = _old_episodes(seed)
    _same_reads(path, eps)
    for k in range(len(ds.shards)):  # zarr-python agrees
        for name in ("tty_chars", "symbols", "cursor"):
            np.testing.assert_array_equal(ds.array(k, name)[0:ds.shards[k]["steps"]],
                                          ds.array(k, name, fast=False)[:])
    # resuming it at the defaults: the new shard is blosc, the manifest says 1.4, everything reads
    p = tmp_path / "ds"
    shutil.copytree(path, p)
    extra = make_episode(rng, 7)
    with TrajectoryWriter(p) as w:
        w.add_episode(extra)
    ds = _same_reads(p, eps + [extra])
    assert _codecs(ds) == [codec, codec, "blosc"] and ds.manifest["format_version"] == "1.4"
    # ... while one resumed with zstd keeps its version
    q = tmp_path / "dz"
    shutil.copytree(path, q)
    with TrajectoryWriter(q, codec="zstd") as w:
        w.add_episode(extra)
    assert ldd_data.open(q).manifest["format_version"] == version
    _same_reads(q, eps + [extra])
