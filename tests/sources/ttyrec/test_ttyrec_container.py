"""Containers: format detection, compression, multi-part games, damaged input, bounded memory."""
from __future__ import annotations

import bz2
import struct
import tracemalloc

import numpy as np
import pytest

from _ttyrec_build import records_nle, records_v1, screen_text, write
from ldd_data.sources.ttyrec import (Geometry, TtyrecError, decode, decode_records, detect,
                                     iter_parts, iter_records)

COMPRESSIONS = ["none", "bz2", "gzip", "xz"]
V1 = records_v1([b"\x1b[2J\x1b[Hone", b" two", b"\x1b[2;1Hthree"])


@pytest.mark.parametrize("compression", COMPRESSIONS)
def test_compression_is_detected_from_the_bytes(tmp_path, compression):
    path = write(tmp_path / "game.dat", V1, compression)  # the name says nothing
    info = detect(path)
    assert (info.compression, info.version) == (compression, 1)
    recs = list(iter_records(path))
    assert [r.data for r in recs] == [b"\x1b[2J\x1b[Hone", b" two", b"\x1b[2;1Hthree"]
    assert [(r.sec, r.usec, r.channel) for r in recs] == [(1_600_000_000, 0, 0),
                                                         (1_600_000_001, 1000, 0),
                                                         (1_600_000_002, 2000, 0)]
    assert recs[1].timestamp == pytest.approx(1_600_000_001.001)
    (b,) = decode(path)
    assert screen_text(b.tty_chars[2])[:2] == ["one two", "three"]


@pytest.mark.parametrize("items,version", [
    ([b"hello", ("key", 104), b"x"], 2),
    ([b"hello", ("score", 3), ("key", 104), b"x"], 3),
    ([("key", 0), b"\x00\x01\x02"], 2),
])
def test_nle_versions_are_detected(tmp_path, items, version):
    path = write(tmp_path / "g.ttyrec", records_nle(items), "bz2")
    assert detect(path).version == version
    assert [r.channel for r in iter_records(path)] == [
        0 if isinstance(i, bytes) else (1 if i[0] == "key" else 2) for i in items]


def test_v1_payload_starting_with_channel_like_bytes_is_still_v1(tmp_path):
    recs = records_v1([b"\x00\x01", b"\x02abc", b"\x01"])
    assert detect(write(tmp_path / "a", recs)).version == 1


def test_multi_part_game_is_one_stream(tmp_path):
    p1 = write(tmp_path / "p1.ttyrec.bz2", records_v1([b"\x1b[2J\x1b[HAB", b"\x1b[1;100H"]), "bz2")
    p2 = write(tmp_path / "p2.ttyrec.gz", records_v1([b"\x1b[1;3HC", b"\x1b[2;1HD"], 1_700_000_000),
               "gzip")
    recs = list(iter_parts([p1, p2]))
    assert [r.part for r in recs] == [0, 0, 1, 1]
    assert [r.sec for r in recs] == [1_600_000_000, 1_600_000_001, 1_700_000_000, 1_700_000_001]
    batches = list(decode([p1, p2], batch_size=3))
    # one terminal size per batch: part 1 is 100 columns wide, part 2 80
    assert [(b.start, len(b), b.terminal) for b in batches] == [(0, 2, (24, 100)), (2, 2, (24, 80))]
    part = np.concatenate([b.part for b in batches])
    assert part.tolist() == [0, 0, 1, 1]
    last = batches[-1].tty_chars[-1]
    assert screen_text(last)[:2] == ["ABC", "D"]  # the terminal carries over between parts
    assert batches[0].tty_cursor[1].tolist() == [0, 80]  # part 1 is 100 columns wide
    assert batches[1].tty_cursor[0].tolist() == [0, 3]


def test_decode_records_from_a_caller_stream():
    recs = [(1, 0, 0, b"\x1b[HX"), (2, 5, 1, b"k"), (3, 0, 0, b"Y")]
    (b,) = decode_records([(Geometry(80, 24, "utf-8"), recs)])
    assert screen_text(b.tty_chars[1])[0] == "XY" and b.action.tolist() == [ord("k"), -1]


# ---- damaged input ------------------------------------------------------------------------------

def _err(path, **kw) -> tuple[TtyrecError, int]:
    frames = 0
    with pytest.raises(TtyrecError) as ei:
        for b in decode(path, batch_size=2, **kw):
            frames += len(b)
    e = ei.value
    assert str(path) in str(e)
    assert e.frames == frames
    return e, frames


@pytest.mark.parametrize("compression", ["none", "bz2", "gzip"])
def test_empty_file(tmp_path, compression):
    e, n = _err(write(tmp_path / "e.ttyrec", b"", compression))
    assert "empty file" in str(e) and n == 0


@pytest.mark.parametrize("replay", [0, 1 << 20])
def test_truncated_mid_header_keeps_the_frames_before(tmp_path, replay):
    path = write(tmp_path / "t.ttyrec.bz2", V1 + b"\x01\x02\x03\x04\x05", "bz2")
    e, n = _err(path, replay_bytes=replay)
    assert "truncated record header: 5 of 12 bytes" in str(e)
    assert n == 3 and e.record == 3 and e.offset == len(V1)


@pytest.mark.parametrize("replay", [0, 1 << 20])
def test_truncated_mid_payload(tmp_path, replay):
    data = V1 + struct.pack("<iii", 1_600_000_009, 0, 100) + b"x" * 10
    e, n = _err(write(tmp_path / "t.ttyrec", data), replay_bytes=replay)
    assert "truncated payload: 10 of 100 bytes" in str(e) and n == 3
    # the partial game: exactly the frames of the undamaged prefix
    frames = []
    with pytest.raises(TtyrecError):
        for b in decode(tmp_path / "t.ttyrec", batch_size=2, replay_bytes=replay):
            frames.append(b.tty_chars)
    (whole,) = decode(write(tmp_path / "ok.ttyrec", V1))
    assert np.array_equal(np.concatenate(frames), whole.tty_chars)


def test_header_claiming_2_gib_is_refused_without_allocating_it(tmp_path):
    data = V1 + struct.pack("<iii", 1_600_000_009, 0, 2**31 - 1) + b"x" * 1000
    path = write(tmp_path / "big.ttyrec.bz2", data, "bz2")
    tracemalloc.start()
    try:
        e, n = _err(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert "claims a 2147483647-byte payload" in str(e) and n == 3
    assert peak < 16 << 20


def test_negative_length(tmp_path):
    e, n = _err(write(tmp_path / "n.ttyrec", V1 + struct.pack("<iii", 5, 0, -4)))
    assert "negative payload length -4" in str(e) and n == 3


def test_bad_microseconds_mid_file(tmp_path):
    e, _ = _err(write(tmp_path / "u.ttyrec", V1 + struct.pack("<iii", 5, 2_000_000, 1) + b"x"))
    assert "microseconds 2000000 out of range" in str(e)


def test_bad_channel_in_v2(tmp_path):
    data = records_nle([b"a", ("key", 1)]) + struct.pack("<iiiB", 9, 0, 1, 7) + b"z"
    e, n = _err(write(tmp_path / "c.ttyrec", data))
    assert "unknown channel 7" in str(e) and n == 1


def test_random_bytes(tmp_path):
    rng = np.random.default_rng(3)
    for i in range(5):
        path = write(tmp_path / f"r{i}.ttyrec", rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
        _err(path)


def test_a_few_bytes(tmp_path):
    e, _ = _err(write(tmp_path / "s.ttyrec", b"\x01\x02\x03"))
    assert "truncated record header: 3 of 12 bytes" in str(e)


@pytest.mark.parametrize("compression", ["bz2", "gzip"])
def test_corrupt_compressed_data(tmp_path, compression):
    big = records_v1([b"\x1b[H" + bytes([65 + i % 26]) * 50 for i in range(3000)])
    path = write(tmp_path / "c.ttyrec", big, compression)
    raw = bytearray(path.read_bytes())
    mid = len(raw) // 2
    raw[mid:mid + 16] = bytes(16)
    path.write_bytes(bytes(raw))
    e, _ = _err(path)
    if compression == "bz2":  # bz2 checks every block: the decompressor itself reports it
        assert "corrupt bz2 data" in str(e)
    else:  # deflate only checks at the end: the garbage is usually caught as a bad header first
        assert any(w in str(e) for w in ("corrupt", "truncated", "claims", "out of range",
                                          "negative", "channel")), str(e)


@pytest.mark.parametrize("compression", ["bz2", "gzip"])
def test_cut_compressed_file(tmp_path, compression):
    path = write(tmp_path / "c.ttyrec", V1 * 50, compression)
    path.write_bytes(path.read_bytes()[:-20])
    e, _ = _err(path)
    assert f"the {compression} stream is truncated" in str(e) or f"corrupt {compression}" in str(e)


def test_missing_file(tmp_path):
    e, _ = _err(tmp_path / "nope.ttyrec")
    assert "cannot open" in str(e)


def test_damaged_second_part_names_that_part(tmp_path):
    p1 = write(tmp_path / "p1.ttyrec", V1)
    p2 = write(tmp_path / "p2.ttyrec", V1 + b"\x00")
    frames = 0
    with pytest.raises(TtyrecError) as ei:
        for b in decode([p1, p2]):
            frames += len(b)
    assert str(p2) in str(ei.value) and str(p1) not in str(ei.value)
    assert frames == 6 == ei.value.frames


# ---- bounded memory -----------------------------------------------------------------------------

def test_memory_stays_bounded_on_a_large_game(tmp_path):
    # 12 MB of terminal output: decoding keeps at most the replay buffer plus one batch.
    row = b"\x1b[%d;1H" + b"x" * 150
    chunks = [row % (i % 24 + 1) for i in range(80_000)]
    path = write(tmp_path / "large.ttyrec", records_v1(chunks))
    assert path.stat().st_size > 12_000_000
    for replay, bound in ((0, 8 << 20), (4 << 20, 12 << 20)):
        tracemalloc.start()
        try:
            n = 0
            for b in decode(path, batch_size=256, replay_bytes=replay):
                n += len(b)
                del b
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        assert n == 80_000
        assert peak < bound, (replay, peak)


# ---- decompressing ahead (a second thread) ------------------------------------------------------

def test_prefetched_files_read_the_same_and_fail_the_same(tmp_path):
    from ldd_data.sources.ttyrec import container
    big = records_v1([b"\x1b[H" + bytes([65 + i % 26]) * 50 for i in range(3000)])
    good = write(tmp_path / "good.ttyrec", big, "bz2")
    bad = write(tmp_path / "bad.ttyrec", big, "bz2")
    raw = bytearray(bad.read_bytes())
    raw[len(raw) // 2:len(raw) // 2 + 16] = bytes(16)
    bad.write_bytes(bytes(raw))
    cut = write(tmp_path / "cut.ttyrec", big, "bz2")
    cut.write_bytes(cut.read_bytes()[:-20])
    plain = write(tmp_path / "plain.ttyrec", big, "none")
    want = {p: [b.tty_chars for b in decode(p)] for p in (good, plain)}
    errors = {p: (str(_err(p)[0]), _err(p)[1]) for p in (bad, cut)}
    container.prefetch([good, bad, cut, plain])
    assert b"".join(container._prefetched[str(good)].result()[1]) == bz2.decompress(good.read_bytes())
    assert container._prefetched[str(bad)].result() is None  # read again in the foreground
    for p, frames in want.items():
        got = [b.tty_chars for b in decode(p)]
        assert len(got) == len(frames) and all((a == b).all() for a, b in zip(got, frames))
    for p, (msg, n) in errors.items():
        e, frames = _err(p)
        assert (str(e), frames) == (msg, n)
    assert not container._prefetched  # each prefetched file is served once
    container.prefetch([good])
    container.forget_prefetched()
    assert not container._prefetched


def test_prefetch_stops_at_its_byte_budget(tmp_path, monkeypatch):
    from ldd_data.sources.ttyrec import container
    a, b = (write(tmp_path / f"{n}.ttyrec", V1 * 100, "bz2") for n in "ab")
    monkeypatch.setattr(container, "PREFETCH_MAX_COMPRESSED", a.stat().st_size + 1)
    container.prefetch([a, b])
    assert list(container._prefetched) == [str(a)]
    container.forget_prefetched()
