"""Killed writers, flipped bytes, missing and truncated files: errors name the file, nothing committed
is lost."""
import hashlib
import json
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import ldd_data
from ldd_data import DatasetError, TrajectoryWriter
from ldd_data.validate import validate
from tests.conftest import ALL_FIELDS, make_episode

N_SOURCES = 400
CHILD = textwrap.dedent("""
    import hashlib, sys
    import numpy as np
    import ldd_data
    F = [ldd_data.FieldSpec("tty_chars", "uint8", (24, 80)),
         ldd_data.FieldSpec("message", "string", (), "text")]
    path, n = sys.argv[1], int(sys.argv[2])
    with ldd_data.TrajectoryWriter(path, fields=F, shard_bytes=300_000, commit_interval=0) as w:
        print("ready", flush=True)
        for i in range(n):
            key = hashlib.sha256(str(i).encode()).hexdigest()
            if w.has_source(key):
                continue
            with w.source(key, path=f"src/{i}"):
                for part in range(1 + i % 3):
                    length = 20 + (i * 7 + part) % 90
                    w.add_episode(ldd_data.Episode(
                        steps={"tty_chars": np.full((length, 24, 80), (i + part) % 256, np.uint8),
                               "message": [f"{i}:{part}:{t}" for t in range(length)]},
                        source="child", metadata={"i": i, "part": part}))
            print("committed", flush=True)
""")


def check_content(ds):
    """Every committed episode is whole and exactly what the child wrote for its source."""
    seen = {}
    for eid in ds.episode_ids():
        info = ds.episode_info(eid)
        i, part = info["metadata"]["i"], info["metadata"]["part"]
        ep = ds.episode(eid)
        length = 20 + (i * 7 + part) % 90
        assert len(ep["message"]) == length
        assert (ep["tty_chars"] == (i + part) % 256).all()
        assert ep["message"][-1] == f"{i}:{part}:{length - 1}"
        seen.setdefault(i, set()).add(part)
    for i, parts in seen.items():  # a source is in whole or not at all
        assert parts == set(range(1 + i % 3)), (i, parts)
    return seen


def test_killed_writer_keeps_last_commit_and_resumes(tmp_path):
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    path = tmp_path / "ds"
    counts = []
    # kill points counted in commits, not seconds, so a loaded machine moves them only a little:
    # each run is killed after `commits` sources of its own plus `delay` into the next one
    for commits, delay in ((0, 0.0), (1, 0.01), (3, 0.03), (6, 0.0), (10, 0.05)):
        p = subprocess.Popen([sys.executable, str(script), str(path), str(N_SOURCES)],
                             stdout=subprocess.PIPE, text=True)
        assert p.stdout.readline().strip() == "ready"
        for _ in range(commits):
            assert p.stdout.readline().strip() == "committed"
        time.sleep(delay)
        p.send_signal(signal.SIGKILL)
        p.wait()
        rep = validate(path)
        assert rep.ok, rep.problems
        ds = ldd_data.open(path)
        seen = check_content(ds)
        counts.append(len(seen))
    assert counts == sorted(counts)  # resumed runs only add
    assert counts[-1] > counts[0]
    r = subprocess.run([sys.executable, str(script), str(path), str(N_SOURCES)], capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stderr
    ds = ldd_data.open(path)
    seen = check_content(ds)
    assert sorted(seen) == list(range(N_SOURCES))  # each source exactly once
    assert ds.num_episodes == sum(1 + i % 3 for i in range(N_SOURCES))
    rep = validate(path)
    assert rep.ok and not rep.warnings, (rep.problems, rep.warnings)


@pytest.fixture
def dataset(tmp_path, rng):
    path = tmp_path / "ds"
    with TrajectoryWriter(path, fields=ALL_FIELDS, shard_bytes=40_000) as w:
        for n in (10, 25, 7, 30):
            w.add_episode(make_episode(rng, n))
    assert validate(path).ok
    return path


def _manifest(path):
    return json.loads((path / "manifest.json").read_text())


def _files(path, pattern):
    return sorted(r for r in _manifest(path)["files"] if pattern in r)


def flip(path: Path, offset: int = None):
    b = bytearray(path.read_bytes())
    i = len(b) // 2 if offset is None else offset
    b[i] ^= 0x40
    path.write_bytes(bytes(b))


def test_validate_catches_a_flipped_byte_in_each_kind_of_file(dataset):
    for pattern in ("/arrays.zarr/tty_chars/c/", "steps.parquet", "episodes.parquet", "stats.json"):
        rel = _files(dataset, pattern)[0]
        backup = (dataset / rel).read_bytes()
        flip(dataset / rel)
        rep = validate(dataset)
        assert not rep.ok
        assert any(rel in p and "sha256 mismatch" in p for p in rep.problems), rep.problems
        (dataset / rel).write_bytes(backup)
    assert validate(dataset).ok


def test_reader_names_the_tampered_zarr_file(dataset):
    rel = _files(dataset, "/arrays.zarr/tty_chars/c/")[0]
    flip(dataset / rel, 40)  # inside the first chunk: its crc32c fails
    ds = ldd_data.open(dataset)
    with pytest.raises(DatasetError, match=r"arrays.zarr/tty_chars/c/0/0/0: chunk 0 fails its crc32c check"):
        ds.episode(0)
    assert ds.episode(0, fields=["message"])["message"]  # other fields still read
    with pytest.raises(Exception, match="crc32c|checksum|Checksum"):  # zarr-python agrees
        ds.array(0, "tty_chars", fast=False)[0:5]


def test_reader_names_a_truncated_or_missing_zarr_shard(dataset):
    rel = _files(dataset, "/arrays.zarr/symbols/c/")[0]
    p = dataset / rel
    whole = p.read_bytes()
    flip(p, len(whole) - 10)  # inside the shard index, at the end of the file
    with pytest.raises(DatasetError, match=r"symbols/c/0/0/0/0: shard index fails its crc32c check"):
        ldd_data.open(dataset).episode(0)
    p.write_bytes(whole[:-10])  # the size check, on opening, sees a truncation first
    with pytest.raises(DatasetError, match=r"symbols/c/0/0/0/0: \d+ bytes, the manifest says \d+"):
        ldd_data.open(dataset).episode(0)
    p.unlink()
    with pytest.raises(DatasetError, match=r"symbols/c/0/0/0/0: missing"):
        ldd_data.open(dataset).episode(0)


def test_missing_shard_and_missing_file(dataset):
    m = _manifest(dataset)
    shutil.rmtree(dataset / "shards" / f"{m['shards'][1]['id']:06d}")
    rep = validate(dataset)
    assert sum("missing (listed in the manifest)" in p for p in rep.problems) >= 4
    assert any(f"shards/{m['shards'][1]['id']:06d}/steps.parquet: missing" in p for p in rep.problems)
    ds = ldd_data.open(dataset)
    start = m["shards"][1]["start"]
    with pytest.raises(DatasetError, match=r"steps.parquet: missing"):
        ds.steps(start, start + 1)


def test_truncated_parquet_is_named(dataset):
    rel = _files(dataset, "steps.parquet")[0]
    p = dataset / rel
    p.write_bytes(p.read_bytes()[:-100])
    rep = validate(dataset, checksums=False)
    assert any(rel in x and "truncated or rewritten" in x for x in rep.problems), rep.problems
    ds = ldd_data.open(dataset)
    with pytest.raises(DatasetError, match=rf"{rel}: unreadable Parquet"):
        ds.steps(0, 1)


def _rewrite_parquet(dataset, rel, change):
    """Change a table and re-record its checksum, so only the semantic checks can catch it."""
    p = dataset / rel
    t = pq.read_table(p)
    t = change(t)
    pq.write_table(t, p, compression="zstd")
    m = _manifest(dataset)
    m["files"][rel] = {"sha256": hashlib.sha256(p.read_bytes()).hexdigest(), "bytes": p.stat().st_size}
    (dataset / "manifest.json").write_text(json.dumps(m))


def test_validate_catches_a_wrong_offset(dataset):
    rel = _files(dataset, "episodes.parquet")[-1]

    def shift(t):
        offs = t["offset"].to_numpy().copy()
        offs[-1] += 3
        return t.set_column(t.schema.get_field_index("offset"), t.schema.field("offset"),
                            pa.array(offs, pa.int64()))
    _rewrite_parquet(dataset, rel, shift)
    rep = validate(dataset)
    assert any("has offset" in p and "expected" in p for p in rep.problems), rep.problems


def test_validate_catches_wrong_t_and_done(dataset):
    rel = _files(dataset, "steps.parquet")[0]

    def bad(t):
        tt = t["t"].to_numpy().copy()
        tt[2] = 99
        done = t["done"].to_numpy().copy()
        done[0] = True
        t = t.set_column(t.schema.get_field_index("t"), t.schema.field("t"), pa.array(tt, pa.int64()))
        return t.set_column(t.schema.get_field_index("done"), t.schema.field("done"), pa.array(done))
    _rewrite_parquet(dataset, rel, bad)
    rep = validate(dataset)
    assert any("t is 99, expected 2" in p for p in rep.problems), rep.problems
    assert any("done marks" in p for p in rep.problems)


def test_manifest_missing_or_broken(dataset, tmp_path):
    m = (dataset / "manifest.json").read_text()
    (dataset / "manifest.json").write_text(m[: len(m) // 2])
    with pytest.raises(DatasetError, match="manifest.json: not valid JSON"):
        ldd_data.open(dataset)
    assert "not valid JSON" in validate(dataset).problems[0]
    bad = m.replace(f'"format_version": "{ldd_data.FORMAT_VERSION}"', '"format_version": "7.0"')
    assert bad != m
    (dataset / "manifest.json").write_text(bad)
    with pytest.raises(DatasetError, match="format version 7.0 is not supported"):
        ldd_data.open(dataset)
    (dataset / "manifest.json").unlink()
    with pytest.raises(DatasetError, match="neither a dataset"):
        ldd_data.open(dataset)
    with pytest.raises(DatasetError, match="no such dataset directory"):
        ldd_data.open(tmp_path / "nope" / "deeper")


def test_orphan_shards_are_warned_and_cleaned(dataset, rng):
    orphan = dataset / "shards" / "000999"
    orphan.mkdir()
    (orphan / "steps.parquet").write_bytes(b"partial")
    rep = validate(dataset)
    assert rep.ok and any("interrupted writer" in w for w in rep.warnings)
    with TrajectoryWriter(dataset) as w:
        w.add_episode(make_episode(rng, 3))
    assert not orphan.exists()
    assert validate(dataset).ok
