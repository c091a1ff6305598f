"""`ldd-data ingest ttyrec`: recorded games in, bad files reported, resume, parallel workers."""
import bz2
import gzip
import json
import struct
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import ldd_data
from ldd_data.cli import main
from ldd_data.sources.nethack.record import record
from ldd_data.sources.nethack.recordings import REPORT, ingest_ttyrec
from ldd_data.validate import validate

NLE_TESTS = Path(__import__("nle").__file__).parent / "tests"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    d = tmp_path_factory.mktemp("rec") / "nle_data"
    record(d, episodes=4, policy="walk", max_steps=150, progress=False)
    return d


def _v1(records):
    return b"".join(struct.pack("<iii", 1_600_000_000 + i, 0, len(r)) + r for i, r in enumerate(records))


def bad_files(root: Path) -> dict[str, Path]:
    root.mkdir(parents=True, exist_ok=True)
    good = _v1([b"\x1b[2J\x1b[HHello", b"\x1b[2;1Hworld",
                b"\x1b[24;1HDlvl:1 $:0 HP:1(1) Pw:0(0) AC:9 Xp:1/0 T:1"])
    files = {
        "empty": b"",
        "random": np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes(),
        "mid_header": good + b"\x01\x02\x03\x04\x05",
        "mid_payload": good + struct.pack("<iii", 1_600_000_100, 0, 500) + b"x" * 20,
        "huge": good + struct.pack("<iii", 1_600_000_100, 0, 2**31 - 1) + b"abc",
    }
    out = {}
    for name, data in files.items():
        p = root / f"{name}.ttyrec"
        p.write_bytes(data)
        out[name] = p
    (root / "corrupt.ttyrec.bz2").write_bytes(bz2.compress(good)[:-30] + b"\x00" * 30)
    (root / "corrupt.ttyrec.gz").write_bytes(gzip.compress(good)[:15] + b"garbage" * 10)
    out["corrupt_bz2"], out["corrupt_gz"] = root / "corrupt.ttyrec.bz2", root / "corrupt.ttyrec.gz"
    (root / "good.ttyrec").write_bytes(good)
    out["good"] = root / "good.ttyrec"
    return out


def test_recorded_games_ingest_validate_and_resume(recorded, tmp_path):
    out = tmp_path / "ds"
    r = ingest_ttyrec([recorded], out, progress=False)
    s = r["summary"]
    assert (s["games"], s["ok"], s["failed"]) == (4, 4, 0) and s["frames"] > 100
    assert validate(out).ok
    ds = ldd_data.open(out)
    assert ds.num_episodes == 4 and ds.num_steps == s["frames"]
    for eid in ds.episode_ids():
        info = ds.episode_info(eid)
        x = info["metadata"]["xlogfile"]
        # a game the recorder stopped, or (rarely, within 150 steps) one that NetHack ended itself
        assert x["role"] == "Mon" and x["death"] and x["player"].startswith("player-")
        assert info["metadata"]["ttyrec_version"] == 3 and info["licence"] == "NetHack General Public License"
        ep = ds.episode(eid)
        assert "logged" in ep["action_source"]
        assert (ep["action"][np.array(ep["action_source"]) == "logged"] > 0).all()
        assert any("Dlvl:" in s for s in ep["status"]) and ep["timestamp"][0] > 1.6e9
        assert ep["tty_chars"].shape[1:] == (24, 80)
    on_disk = json.loads((out / REPORT).read_text())
    assert [e["status"] for e in on_disk["sources"]] == ["ok"] * 4
    again = ingest_ttyrec([recorded], out, progress=False)["summary"]
    assert (again["ok"], again["skipped"], again["frames"]) == (0, 4, 0)
    assert ldd_data.open(out).num_episodes == 4


def test_bad_inputs_are_reported_and_nothing_else_is_lost(tmp_path):
    bad_files(tmp_path / "in")
    r = CliRunner().invoke(main, ["ingest", "ttyrec", str(tmp_path / "in"), "--out", str(tmp_path / "ds")])
    assert r.exit_code == 1, r.output
    report = json.loads((tmp_path / "ds" / REPORT).read_text())
    status = {Path(e["source"]).name: e for e in report["sources"]}
    assert status["good.ttyrec"]["status"] == "ok" and status["good.ttyrec"]["frames"] == 3
    for name in ("empty", "random", "mid_header", "mid_payload", "huge"):
        e = status[f"{name}.ttyrec"]
        assert e["status"] == "failed" and f"{name}.ttyrec" in e["error"], e
    for name in ("corrupt.ttyrec.bz2", "corrupt.ttyrec.gz"):
        assert status[name]["status"] == "failed" and name in status[name]["error"]
    assert "7 failed" in r.output and "1 ingested" in r.output
    ds = ldd_data.open(tmp_path / "ds")
    assert ds.num_episodes == 1 and validate(tmp_path / "ds").ok
    assert ds.episode(0)["message"][0] == "Hello"


def test_two_workers_give_the_same_dataset(recorded, tmp_path):
    ingest_ttyrec([recorded], tmp_path / "one", workers=1, progress=False)
    two = ingest_ttyrec([recorded], tmp_path / "two", workers=2, progress=False)
    assert two["summary"]["ok"] == 4 and not (tmp_path / "two" / "_workers").exists()
    a, b = ldd_data.open(tmp_path / "one"), ldd_data.open(tmp_path / "two")
    assert a.num_steps == b.num_steps and validate(tmp_path / "two").ok

    def by_path(ds):
        return {ds.episode_info(e)["source_path"]: e for e in ds.episode_ids()}

    pa, pb = by_path(a), by_path(b)
    assert set(pa) == set(pb)
    for path in pa:
        x, y = a.episode(pa[path]), b.episode(pb[path])
        np.testing.assert_array_equal(x["tty_chars"], y["tty_chars"])
        assert x["message"] == y["message"] and x["action_source"] == y["action_source"]


def test_ray_engine_with_two_cpus(recorded, tmp_path):
    pytest.importorskip("ray", reason="ray is an optional extra (pip install 'ldd[ray]')")
    files = bad_files(tmp_path / "bad")
    r = ingest_ttyrec([recorded, files["good"], files["huge"]], tmp_path / "ray", workers=2, engine="ray",
                      progress=False)
    s = r["summary"]
    assert (s["ok"], s["failed"]) == (5, 1), r["sources"]
    local = ingest_ttyrec([recorded, files["good"]], tmp_path / "local", progress=False)
    a, b = ldd_data.open(tmp_path / "local"), ldd_data.open(tmp_path / "ray")
    assert validate(tmp_path / "ray").ok and not (tmp_path / "ray" / "_workers").exists()
    assert a.num_steps == b.num_steps == local["summary"]["frames"]
    sa = sorted(a.episode_info(e)["source_sha256"] for e in a.episode_ids())
    sb = sorted(b.episode_info(e)["source_sha256"] for e in b.episode_ids())
    assert sa == sb


def test_public_server_layout_multipart_game_with_xlogfile(tmp_path):
    """A game split over two files of a player, matched to its xlogfile row, becomes one episode."""
    from ldd_data.sources.nethack.layout import altorg_time
    from ldd_data.sources.ttyrec import decode
    src = NLE_TESTS / "2017-07-28.18_44_17.ttyrec.bz2"
    raw = bz2.decompress(src.read_bytes())
    # cut the record stream in two at a record boundary
    pos, cuts = 0, []
    while pos < len(raw):
        n = struct.unpack_from("<iii", raw, pos)[2]
        pos += 12 + n
        cuts.append(pos)
    mid = cuts[len(cuts) // 2]
    root = tmp_path / "server"
    (root / "Zed").mkdir(parents=True)
    (root / "Zed" / "2017-07-28.18:44:17.ttyrec").write_bytes(raw[:mid])
    (root / "Zed" / "2017-07-28.19:30:00.ttyrec.gz").write_bytes(gzip.compress(raw[mid:]))
    start = int(altorg_time("2017-07-28.18:44:17.ttyrec"))
    (root / "xlogfile").write_text("version=3.6.0\tpoints=1234\tname=Zed\trole=Val\trace=Hum\tgender=Fem\t"
                                   "align=Neu\tdeath=ascended\tturns=50000\tmaxlvl=50\t"
                                   f"starttime={start - 60}\tendtime={start + 7200}\n")
    r = ingest_ttyrec([root], tmp_path / "ds", progress=False)
    assert r["summary"]["ok"] == 1, r["sources"]
    ds = ldd_data.open(tmp_path / "ds")
    info = ds.episode_info(0)
    whole = sum(len(b) for b in decode([src]))
    assert ds.num_episodes == 1 and info["length"] == whole
    assert info["metadata"]["parts"] == ["Zed/2017-07-28.18:44:17.ttyrec",
                                         "Zed/2017-07-28.19:30:00.ttyrec.gz"]
    assert info["won"] is True and info["score"] == 1234.0 and info["death"] == "ascended"
    x = info["metadata"]["xlogfile"]
    # the xlogfile name is pseudonymised; the file paths (provenance) keep the server's layout
    assert x["role"] == "Val" and x["maxlvl"] == 50
    assert "Zed" not in json.dumps(x) and x["player"].startswith("player-")
    assert set(ds.episode(0)["action_source"]) == {"none"}  # v1: action-free
    ref = np.concatenate([b.tty_chars for b in decode([src])])
    np.testing.assert_array_equal(ds.episode(0)["tty_chars"], ref)  # joined exactly as the whole file


def test_interrupted_parallel_run_is_recovered(recorded, tmp_path):
    from ldd_data.format.writer import TrajectoryWriter
    from ldd_data.parallel import WORKERS_DIR
    from ldd_data.sources.nethack.convert import convert_game
    from ldd_data.sources.nethack.layout import discover
    from ldd_data.sources.nethack.screen import NETHACK_TTY_FIELDS
    out = tmp_path / "ds"
    games, _ = discover([recorded])
    # finished, never merged
    with TrajectoryWriter(out / WORKERS_DIR / "w000", fields=NETHACK_TTY_FIELDS) as w:
        for g in games[:2]:
            assert convert_game(w, g)["status"] == "ok"
    (out / WORKERS_DIR / "w001").mkdir(parents=True)  # one that died before its first commit
    r = ingest_ttyrec([recorded], out, workers=2, progress=False)
    s = r["summary"]
    assert s["recovered_episodes"] == 2 and (s["ok"], s["skipped"]) == (2, 2)
    ds = ldd_data.open(out)
    assert ds.num_episodes == 4 and len({ds.episode_info(e)["source_sha256"] for e in ds.episode_ids()}) == 4
    assert validate(out).ok and not (out / WORKERS_DIR).exists()


def test_helper_threads_give_the_same_dataset(recorded, tmp_path):
    """Prefetching the next game and writing a shard's files in threads change no byte."""
    import json as _json
    ingest_ttyrec([recorded], tmp_path / "ahead", progress=False, threads=True)
    ingest_ttyrec([recorded], tmp_path / "plain", progress=False, threads=False)
    ma, mb = (_json.loads((tmp_path / d / "manifest.json").read_text()) for d in ("ahead", "plain"))
    assert ma["files"] == mb["files"] and ma["stats"] == mb["stats"]  # byte for byte, by checksum
