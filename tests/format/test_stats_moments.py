"""Numeric statistics keep stable moments (mean, m2): a large offset (Unix times) costs no precision,
shards merge to the same mean and std in any grouping, and shards from before them still merge."""
import json
import math
import random
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

import ldd_data
from ldd_data.format import statistics as st
from ldd_data.format.recovery import load_stats
from ldd_data.format.schema import FieldSpec
from ldd_data.format.writer import TrajectoryWriter

DATA = Path(__file__).parent / "data"
T0 = 1.8e9  # seconds since 1970, as in a recording's key times

FIELDS = [FieldSpec("clock", "float64", (), "scalar"), FieldSpec("key_times", "list<float64>", (), "scalar"),
          FieldSpec("ticks", "int64", (2,), "scalar"),  # an integer without a histogram
          FieldSpec("big", "int64", (3,), "grid")]  # an integer with one


def _naive_std(v: np.ndarray) -> float:
    """The std the sums of values and squares gave (what the manifests said before)."""
    s, q = float(v.sum()), float(np.square(v).sum())
    return math.sqrt(max(q / v.size - (s / v.size) ** 2, 0.0))


def _episodes(rng, count):
    out = []
    for _ in range(count):
        n = int(rng.integers(20, 60))
        keys = [list(T0 + np.sort(rng.uniform(0, 4, int(rng.integers(0, 4))))) for _ in range(n)]
        out.append({"clock": T0 + rng.uniform(0, 4, n), "key_times": keys,
                    "ticks": (10**15 + rng.integers(0, 1000, (n, 2))).astype(np.int64),
                    "big": (1_800_000_000 + rng.integers(-3, 9, (n, 3))).astype(np.int64),
                    "action": rng.integers(0, 5, n)})
    return out


def _write(root, episodes, **kw):
    with TrajectoryWriter(root, fields=FIELDS, name="offsets", shard_bytes=1500, **kw) as w:
        for ep in episodes:
            h = w.begin_episode("test")
            n = len(ep["clock"])
            for i in range(0, n, 16):
                h.append({k: v[i:i + 16] for k, v in ep.items()})
            h.finish()
    return json.loads((root / "manifest.json").read_text())


def _truth(episodes):
    return {"clock": np.concatenate([e["clock"] for e in episodes]),
            "key_times": np.array([x for e in episodes for row in e["key_times"] for x in row]),
            "ticks": np.concatenate([e["ticks"] for e in episodes]).ravel(),
            "big": np.concatenate([e["big"] for e in episodes]).ravel()}


def _std(v: np.ndarray) -> float:
    """numpy's std, about a value of the data (exact differences): 1e-10 closer than np.std(v)."""
    return float(np.std((v - v[0]).astype(np.float64)))


def _check(stats, truth):
    for name, v in truth.items():
        s = stats[name]
        assert s["count"] == v.size
        assert s["mean"] == pytest.approx(v.mean(), rel=1e-15)
        assert s["std"] == pytest.approx(_std(v), rel=1e-13), name


def test_large_offset_std_through_the_writer_and_absorb(tmp_path):
    rng = np.random.default_rng(7)
    episodes = _episodes(rng, 8)
    truth = _truth(episodes)
    t = truth["clock"]
    assert 1.0 < np.std(t) < 1.2 and abs(_naive_std(t) - np.std(t)) > 0.5  # the sums got this wrong
    m = _write(tmp_path / "one", episodes)
    assert len(m["shards"]) > 5
    _check(m["stats"]["steps"], truth)
    # a shard's own statistics hold the stable moments, and still the sums an older ldd adds up
    entry = json.loads((tmp_path / "one/shards/000000/stats.json").read_text())["steps"]["clock"]
    assert {"mean", "m2", "sum", "sumsq"} <= entry.keys()
    # the same steps written as two datasets and merged (as parallel ingest does), and resumed
    _write(tmp_path / "a", episodes[:3])
    _write(tmp_path / "b", episodes[3:5])
    _write(tmp_path / "c", episodes[5:])
    with TrajectoryWriter(tmp_path / "a") as w:
        w.absorb(tmp_path / "b")
    with TrajectoryWriter(tmp_path / "a") as w:  # resumed: running statistics rebuilt from shards
        w.absorb(tmp_path / "c")
    merged = json.loads((tmp_path / "a/manifest.json").read_text())
    _check(merged["stats"]["steps"], truth)
    for name in truth:
        for k in ("mean", "std"):
            assert merged["stats"]["steps"][name][k] == pytest.approx(m["stats"]["steps"][name][k], rel=1e-12)
    # the histogram field's moments come from its histogram, exactly
    hist = m["stats"]["steps"]["big"]["histogram"]
    keys, counts = np.array([int(k) for k in hist]), np.array(list(hist.values()))
    assert np.array_equal(np.repeat(keys, counts), np.sort(truth["big"]))


def test_any_grouping_of_batches_merges_to_the_same_moments():
    rng = np.random.default_rng(3)
    spec = FieldSpec("clock", "float64", (), "scalar")
    batches = [T0 + rng.normal(2.0, 0.5, int(rng.integers(1, 200))) for _ in range(60)]
    parts = []
    for b in batches:
        d = st.new_field_stats(spec)
        st.update_field_stats(d, spec, b)
        parts.append(d)

    def fold(items):
        out = st.new_field_stats(spec)
        for d in items:
            out = st.merge_field_stats(out, d)
        return out

    def tree(items):
        if len(items) == 1:
            return items[0]
        return st.merge_field_stats(tree(items[:len(items) // 2]), tree(items[len(items) // 2:]))

    shuffled = list(parts)
    random.Random(1).shuffle(shuffled)
    chunks = [fold(parts[i:i + 7]) for i in range(0, len(parts), 7)]
    results = [st.summarise(x) for x in (fold(parts), fold(parts[::-1]), tree(parts), fold(shuffled),
                                         fold(chunks))]
    whole = np.concatenate(batches)
    for r in results:
        assert r["count"] == whole.size
        assert r["mean"] == pytest.approx(results[0]["mean"], rel=1e-12)
        assert r["std"] == pytest.approx(results[0]["std"], rel=1e-12)
        assert r["std"] == pytest.approx(_std(whole), rel=1e-13)
    # one update of everything gives the same moments as its batches merged
    one = st.new_field_stats(spec)
    st.update_field_stats(one, spec, whole)
    assert st.summarise(one)["std"] == pytest.approx(results[0]["std"], rel=1e-12)


def test_ordinary_data_summarises_as_the_sums_did():
    rng = np.random.default_rng(5)
    cases = ((FieldSpec("x", "float32", (), "scalar"), rng.normal(3, 2, 500).astype(np.float32)),
             (FieldSpec("g", "int8", (4,), "grid"), rng.integers(-5, 9, (200, 4)).astype(np.int8)),
             (FieldSpec("c", "uint8", (2,), "scalar"), rng.integers(0, 200, (300, 2)).astype(np.uint8)))
    for spec, v in cases:
        d = st.new_field_stats(spec)
        for i in range(0, len(v), 64):
            st.update_field_stats(d, spec, v[i:i + 64])
        s, w = st.summarise(d), v.astype(np.float64)
        assert s["mean"] == pytest.approx(d["sum"] / d["count"], rel=1e-13)
        assert s["std"] == pytest.approx(math.sqrt(d["sumsq"] / d["count"] - (d["sum"] / d["count"]) ** 2),
                                         rel=1e-10)
        assert s["mean"] == pytest.approx(w.mean(), rel=1e-13)
        assert s["std"] == pytest.approx(np.std(w), rel=1e-12)


def _old_style(d):
    """An entry as an ldd before mean and m2 wrote it."""
    return {k: v for k, v in d.items() if k not in ("mean", "m2")}


def test_entries_with_only_sums_still_merge():
    rng = np.random.default_rng(9)
    spec = FieldSpec("hp", "int32", (), "scalar")
    a, b = st.new_field_stats(spec), st.new_field_stats(spec)
    st.update_field_stats(a, spec, rng.integers(0, 50, 100).astype(np.int32))
    st.update_field_stats(b, spec, pa.array(rng.integers(0, 50, 40).astype(np.int32)))
    new = st.summarise(st.merge_field_stats(a, b))
    for x, y in ((_old_style(a), b), (a, _old_style(b)), (_old_style(a), _old_style(b))):
        m = st.merge_field_stats(x, y)
        assert "m2" in m and m["count"] == 140
        assert st.summarise(m)["mean"] == pytest.approx(new["mean"], rel=1e-13)
        assert st.summarise(m)["std"] == pytest.approx(new["std"], rel=1e-10)
    assert st.summarise(_old_style(a))["std"] == pytest.approx(st.summarise(a)["std"], rel=1e-10)
    empty = st.merge_field_stats(_old_style(st.new_field_stats(spec)), st.new_field_stats(spec))
    assert st.summarise(empty)["std"] is None


@pytest.mark.parametrize("version", ["v1.0-zstd", "v1.1-lz4"])
def test_a_dataset_written_before_the_moments_resumes(tmp_path, version):
    root = tmp_path / version
    shutil.copytree(DATA / version, root, ignore=shutil.ignore_patterns("_staging"))
    old = json.loads((root / "manifest.json").read_text())
    shard = json.loads((root / "shards/000000/stats.json").read_text())
    assert "m2" not in shard["steps"]["value"]  # written by an ldd that kept only the sums
    ds = ldd_data.open(root)
    fields = ds.fields
    rebuilt = st.summarise_dataset_stats(load_stats(root, old, fields))
    for name, s in old["stats"]["steps"].items():
        if s["type"] == "numeric" and s["count"]:
            assert rebuilt["steps"][name]["mean"] == pytest.approx(s["mean"], rel=1e-12)
            assert rebuilt["steps"][name]["std"] == pytest.approx(s["std"], rel=1e-11)
            assert rebuilt["steps"][name]["count"] == s["count"]
    before, _ = ds.read(0, ds.num_steps, ["hp", "value"])  # Arrow: nulls kept, not counted
    rng = np.random.default_rng(2)
    add = {"hp": rng.integers(1, 30, 9).astype(np.int32), "value": rng.normal(0, 1, 9).astype(np.float32)}
    steps = {f.name: np.zeros((9, *f.shape), f.np_dtype) for f in fields if f.dense}
    with TrajectoryWriter(root) as w:
        h = w.begin_episode("test")
        h.append({**steps, **add, "message": ["more"] * 9})
        h.finish()
    new = json.loads((root / "manifest.json").read_text())["stats"]["steps"]
    for name in ("hp", "value"):
        v = np.concatenate([before[name].drop_null().to_numpy(), add[name]]).astype(np.float64)
        assert new[name]["count"] == v.size
        assert new[name]["mean"] == pytest.approx(v.mean(), rel=1e-12)
        assert new[name]["std"] == pytest.approx(np.std(v), rel=1e-12)
