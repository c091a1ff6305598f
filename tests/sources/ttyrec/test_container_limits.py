"""Decompressing ahead stays bounded: compression bombs under a memory limit, and the bytes and errors
read through the prefetch thread are those of a plain read, for bz2, gzip and xz alike."""
from __future__ import annotations

import bz2
import gzip
import json
import lzma
import os
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from _ttyrec_build import records_v1, write

from ldd_data.sources.ttyrec import TtyrecError, container, decode, iter_records

COMPRESS = {"bz2": bz2.compress, "gzip": gzip.compress, "xz": lzma.compress}
UNIT = 16 << 20
REPO = Path(__file__).resolve().parents[3]


def _bomb(path: Path, kind: str, head: bytes, zeros: int) -> Path:
    """``head`` then ``zeros`` zero bytes, compressed: concatenated streams of one compressed 16 MiB
    block of zeros (what pbzip2 and friends write), so a few KB expand to gigabytes."""
    unit = COMPRESS[kind](bytes(UNIT))
    with open(path, "wb") as f:
        f.write(COMPRESS[kind](head))
        for _ in range(zeros // UNIT):
            f.write(unit)
    return path


# A child process: warm up (imports, compiled kernels, the prefetch thread), cap its address space at
# its size then plus HEADROOM, run the job, and report how far its peak RSS grew past the warm-up's.
CHILD = textwrap.dedent("""
    import json, resource, sys
    job, args = sys.argv[1], json.loads(sys.argv[2])
    from ldd_data.sources.ttyrec import TtyrecError, container, iter_blocks
    from ldd_data.sources.nethack.recordings import ingest_ttyrec
    ingest_ttyrec([args["good"], args["good2"]], args["out"] + "-warm", progress=False, threads=True)
    vm = next(int(l.split()[1]) * 1024 for l in open("/proc/self/status") if l.startswith("VmSize:"))
    resource.setrlimit(resource.RLIMIT_AS, (vm + args["headroom"], vm + args["headroom"]))
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    res = {}
    if job == "ingest":
        for i, bomb in enumerate(args["bombs"]):
            rep = ingest_ttyrec([args["good"], bomb], args["out"] + str(i), progress=False, threads=True)
            res[bomb] = [(e["status"], e.get("error")) for e in rep["sources"]]
    else:
        for bomb in args["bombs"]:
            container.prefetch([bomb])
            n = payload = 0
            for blk in iter_blocks(bomb):
                n += len(blk)
                payload += blk.payload_bytes
            res[bomb] = [n, payload]
    res["growth"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 - before
    print(json.dumps(res))
""")
HEADROOM = 768 << 20   # the child may map this much more than after its warm-up
BOUND = 200 << 20      # its peak RSS may grow this much while it reads the bombs


def _run_child(job: str, args: dict) -> dict:
    path = os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))
    env = dict(os.environ, PYTHONPATH=path)
    p = subprocess.run([sys.executable, "-c", CHILD, job, json.dumps({**args, "headroom": HEADROOM})],
                       capture_output=True, text=True, env=env, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def _game(i: int) -> bytes:
    return records_v1([b"\x1b[2J\x1b[H" + f"turn {j} of game {i}".encode() for j in range(200)])


def test_bombs_fail_clearly_in_bounded_memory_during_ingest(tmp_path):
    # Good records, a corrupt header, then 1 GiB of zeros: the prefetch thread (decompressing the
    # bomb while the good game is converted) stops at its cap; the reader stops at the damage.
    head = records_v1([b"\x1b[H hello"] * 10) + struct.pack("<iii", 0, 2_000_000, 0)
    bombs = [str(_bomb(tmp_path / f"bomb-{k}.ttyrec.{k}", k, head, 1 << 30)) for k in COMPRESS]
    assert all(os.path.getsize(b) < 1 << 20 for b in bombs)
    good, good2 = (str(write(tmp_path / f"good{i}.ttyrec.bz2", _game(i), "bz2")) for i in (1, 2))
    res = _run_child("ingest", {"good": good, "good2": good2, "bombs": bombs, "out": str(tmp_path / "ds")})
    for b in bombs:
        (s_good, _), (s_bomb, err) = res[b]
        assert s_good == "ok" and s_bomb == "failed", res[b]
        assert b in err and "microseconds 2000000 out of range" in err, err
    assert res["growth"] < BOUND, f"peak RSS grew by {res['growth'] >> 20} MiB reading three 1 GiB bombs"


def test_a_bomb_of_valid_records_is_read_to_the_end_in_bounded_memory(tmp_path):
    # 16 records of 16 MiB (the largest allowed payload): 256 MiB, read whole through the prefetch.
    payload = 16 << 20
    rec = struct.pack("<iii", 1, 0, payload)
    path = tmp_path / "valid-bomb.ttyrec.bz2"
    unit = bz2.compress(rec + bytes(payload))
    path.write_bytes(unit * 16)
    good, good2 = (str(write(tmp_path / f"good{i}.ttyrec.bz2", _game(i), "bz2")) for i in (1, 2))
    res = _run_child("read", {"good": good, "good2": good2, "bombs": [str(path)],
                              "out": str(tmp_path / "ds")})
    assert res[str(path)] == [16, 16 * payload]
    assert res["growth"] < BOUND, f"peak RSS grew by {res['growth'] >> 20} MiB reading a 256 MiB bomb"


# ---- the bytes and errors through the prefetch are those of a plain read ------------------------

def _outcome(path) -> tuple[list, str | None]:
    """Every record of ``path`` and the error that ended it (None at a clean end)."""
    out = []
    try:
        for r in iter_records(path):
            out.append(r)
    except TtyrecError as e:
        return out, str(e)
    return out, None


def _prefetched_outcome(path):
    container.prefetch([path])
    try:
        return _outcome(path)
    finally:
        container.forget_prefetched()


@pytest.mark.parametrize("kind", list(COMPRESS))
def test_prefetch_past_its_cap_reads_the_same_bytes(tmp_path, monkeypatch, kind):
    data = records_v1([b"\x1b[H" + bytes([65 + i % 26]) * (i % 300) for i in range(4000)])
    path = tmp_path / f"game.ttyrec.{kind}"
    third = len(data) // 3
    path.write_bytes(COMPRESS[kind](data[:third]) + COMPRESS[kind](data[third:]))  # two streams
    monkeypatch.setattr(container, "PREFETCH_MAX_HELD", 100_000)
    container.prefetch([path])
    kind_, chunks, rest = container._prefetched[str(path)].result()
    assert kind_ == kind and rest is not None  # stopped at the cap, its stream left open
    assert sum(map(len, chunks)) == 100_000
    ahead = _outcome(path)  # the held bytes, then the rest of that stream
    assert not container._prefetched and rest.closed
    plain = _outcome(path)
    assert plain[1] is None and len(plain[0]) == 4000
    assert ahead == plain
    monkeypatch.setattr(container, "PREFETCH_MAX_HELD", 1 << 30)  # the whole file ahead
    assert _prefetched_outcome(path) == plain
    frames = [(b.tty_chars.tobytes(), b.timestamp.tolist()) for b in decode(path)]
    monkeypatch.setattr(container, "PREFETCH_MAX_HELD", 100_000)
    container.prefetch([path])
    assert [(b.tty_chars.tobytes(), b.timestamp.tolist()) for b in decode(path)] == frames


@pytest.mark.parametrize("kind", list(COMPRESS))
@pytest.mark.parametrize("where", ["before the cap", "after the cap"])
def test_damage_reads_the_same_through_the_prefetch(tmp_path, monkeypatch, kind, where):
    data = records_v1([b"\x1b[H" + bytes([65 + i % 26]) * (i % 300) for i in range(4000)])
    raw = bytearray(COMPRESS[kind](data))
    cut = tmp_path / f"cut.ttyrec.{kind}"
    cut.write_bytes(bytes(raw[:-30]))
    bad = tmp_path / f"bad.ttyrec.{kind}"
    raw[len(raw) * 2 // 3:len(raw) * 2 // 3 + 16] = bytes(16)
    bad.write_bytes(bytes(raw))
    monkeypatch.setattr(container, "PREFETCH_MAX_HELD", 1 << 30 if where == "before the cap" else 50_000)
    for path in (cut, bad):
        plain = _outcome(path)
        assert plain[1] is not None and str(path) in plain[1], plain[1]
        assert _prefetched_outcome(path) == plain
    assert not container._prefetched


def test_forgotten_prefetch_closes_the_stream_it_held(tmp_path, monkeypatch):
    path = write(tmp_path / "game.ttyrec.bz2", _game(0), "bz2")
    monkeypatch.setattr(container, "PREFETCH_MAX_HELD", 1000)
    container.prefetch([path])
    fut = container._prefetched[str(path)]
    rest = fut.result()[2]
    assert rest is not None and not rest.closed
    container.forget_prefetched([path])
    assert rest.closed and not container._prefetched
