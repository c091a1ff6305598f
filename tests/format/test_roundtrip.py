"""Every field kind survives a write and a read; ragged episodes; streaming; resume."""
import json

import numpy as np
import pytest

import ldd_data
from ldd_data import FieldSpec, SchemaError, TrajectoryWriter, WriterError
from tests.conftest import ALL_FIELDS, make_episode


def assert_episode_equal(ep, got):
    n = len(ep.steps["message"])
    for f in ("tty_chars", "symbols", "cursor"):
        np.testing.assert_array_equal(got[f], ep.steps[f])
        assert got[f].dtype == ep.steps[f].dtype
    assert got["message"] == ep.steps["message"]
    np.testing.assert_array_equal(got["hp"], [-1 if v is None else v for v in ep.steps["hp"]])
    np.testing.assert_array_equal(got["value"], ep.steps["value"])
    np.testing.assert_array_equal(got["reward"], ep.steps["reward"])
    np.testing.assert_array_equal(got["timestamp"], ep.steps["timestamp"])
    np.testing.assert_array_equal(got["t"], np.arange(n))
    assert got["done"].tolist() == [False] * (n - 1) + [True]
    if "action" in ep.steps:
        np.testing.assert_array_equal(got["action"], ep.steps["action"])
        assert set(got["action_source"]) == {"logged"}
    else:
        assert (got["action"] == -1).all() and set(got["action_source"]) == {"none"}


@pytest.mark.parametrize("codec", ["lz4", "zstd"])
def test_every_field_kind_round_trips(tmp_path, rng, codec):
    eps = [make_episode(rng, n, split=s, logged=logged) for n, s, logged in
           [(5, "train", True), (1, "train", False), (37, "test", True), (12, "dev", False)]]
    with TrajectoryWriter(tmp_path / "ds", fields=ALL_FIELDS, shard_bytes=40_000, codec=codec) as w:
        ids = [w.add_episode(e) for e in eps]
    ds = ldd_data.open(tmp_path / "ds")
    assert ids == [0, 1, 2, 3]
    assert ds.num_episodes == 4 and ds.num_steps == 55
    assert len(ds.manifest["shards"]) > 1  # the small shard size forced several
    for e, i in zip(eps, ids):
        assert_episode_equal(e, ds.episode(i))
        info = ds.episode_info(i)
        assert info["task"] == "défeat the órder" and info["instruction"] == "" and info["manual"] is None
        assert info["goal"] == "🐉" and info["won"] == e.won and info["score"] == e.score
        assert info["metadata"] == {"n": len(e.steps["message"]), "name": "ünï"}
        assert info["source_path"] == "a/b.ttyrec" and info["licence"] == "MIT"
        assert info["split"] == e.split
    assert ds.episode_ids("test") == [2]
    assert ds.manifest["counts"]["splits"] == {"train": {"episodes": 2, "steps": 6},
                                               "test": {"episodes": 1, "steps": 37},
                                               "dev": {"episodes": 1, "steps": 12}}


def test_window_and_global_steps_cross_shards(tmp_path, rng):
    eps = [make_episode(rng, 40) for _ in range(5)]
    with TrajectoryWriter(tmp_path / "ds", fields=ALL_FIELDS, shard_bytes=50_000) as w:
        for e in eps:
            w.add_episode(e)
    ds = ldd_data.open(tmp_path / "ds")
    whole = np.concatenate([e.steps["tty_chars"] for e in eps])
    for a, b in [(0, 200), (13, 97), (39, 41), (199, 200), (50, 50)]:
        np.testing.assert_array_equal(ds.steps(a, b)["tty_chars"], whole[a:b])
    w = ds.window(3, 35, 10)  # clipped at the episode's end
    np.testing.assert_array_equal(w["tty_chars"], eps[3].steps["tty_chars"][35:])
    assert w["t"].tolist() == [35, 36, 37, 38, 39]
    sel = ds.steps(10, 20, fields=["message"])
    assert "tty_chars" not in sel and sel["message"] == (eps[0].steps["message"][10:20])
    with pytest.raises(IndexError):
        ds.steps(190, 201)
    with pytest.raises(KeyError, match="no episode 9"):
        ds.episode(9)
    with pytest.raises(KeyError, match="no fields"):
        ds.steps(0, 1, fields=["nope"])


def test_ragged_lengths_1_and_100k_streamed(tmp_path):
    fields = [FieldSpec("tty_chars", "uint8", (24, 80)), FieldSpec("message", "string", (), "text")]
    n, batch = 100_000, 10_000

    def frame(i):
        return np.full((24, 80), i % 251, np.uint8)

    with TrajectoryWriter(tmp_path / "ds", fields=fields, shard_bytes=32 << 20) as w:
        w.add_episode(ldd_data.Episode(steps={"tty_chars": frame(7)[None], "message": ["one"]}, source="s"))
        h = w.begin_episode("s")
        for a in range(0, n, batch):
            idx = np.arange(a, a + batch)
            h.append({"tty_chars": np.broadcast_to((idx % 251).astype(np.uint8)[:, None, None],
                                                   (batch, 24, 80)),
                      "message": [str(i) for i in idx]})
        h.finish(won=True)
        w.add_episode(ldd_data.Episode(steps={"tty_chars": frame(9)[None], "message": [""]}, source="s"))
    ds = ldd_data.open(tmp_path / "ds")
    assert ds.episodes["length"].to_pylist() == [1, n, 1]
    assert ds.episodes["offset"].to_pylist() == [0, 1, n + 1]
    assert len(ds.manifest["shards"]) >= 5  # 192 MB of frames in 32 MB shards: the episode spans shards
    big = ds.episode(1, fields=["tty_chars", "message"])
    np.testing.assert_array_equal(big["tty_chars"][:, 0, 0], np.arange(n) % 251)
    assert big["message"][-1] == str(n - 1) and big["done"].sum() == 1 and big["done"][-1]
    assert ds.episode(2)["message"] == [""] and ds.episode(0)["tty_chars"][0, 5, 5] == 7


def test_resume_appends_and_skips_sources(tmp_path, rng):
    path = tmp_path / "ds"
    with TrajectoryWriter(path, fields=ALL_FIELDS) as w:
        with w.source("aa" * 32, path="one.ttyrec", converter="c", licence="L"):
            w.add_episode(make_episode(rng, 3))
    with TrajectoryWriter(path) as w:  # fields come from the manifest
        assert w.has_source("aa" * 32) and not w.has_source("bb" * 32)
        with w.source("bb" * 32, path="two.ttyrec"):
            e = make_episode(rng, 4)
            e.provenance = ldd_data.Provenance(converter="mine")
            eid = w.add_episode(e)
            assert w.has_source("aa" * 32)
        assert w.has_source("bb" * 32)
        with pytest.raises(WriterError, match="already in the dataset"):
            with w.source("bb" * 32):
                pass
    assert eid == 1
    ds = ldd_data.open(path)
    assert ds.num_episodes == 2 and ds.num_steps == 7
    assert set(ds.manifest["sources"]) == {"aa" * 32, "bb" * 32}
    info = ds.episode_info(1)  # provenance defaults to the source's where the episode gives none
    assert ((info["source_path"], info["source_sha256"], info["converter"])
            == ("two.ttyrec", "bb" * 32, "mine"))
    assert ds.episode_info(0)["source_path"] == "a/b.ttyrec"  # the episode's own wins
    assert ds.manifest["sources"]["aa" * 32]["episodes"] == 1
    with pytest.raises(WriterError, match="other specs"):
        TrajectoryWriter(path, fields=ALL_FIELDS[:2])


def test_failed_source_leaves_nothing_even_after_flushes(tmp_path, rng):
    path = tmp_path / "ds"
    with TrajectoryWriter(path, fields=ALL_FIELDS, shard_bytes=30_000) as w:
        w.add_episode(make_episode(rng, 10))  # finished work before the failing source
        with pytest.raises(RuntimeError):
            with w.source("cc" * 32):
                w.add_episode(make_episode(rng, 30))  # ~60 kB: flushes shards inside the source
                h = w.begin_episode("test")
                h.append(make_episode(rng, 30).steps)
                raise RuntimeError("corrupt input")
        assert not w.has_source("cc" * 32)
        after = w.add_episode(make_episode(rng, 2))
    ds = ldd_data.open(path)
    assert ds.episodes["length"].to_pylist() == [10, 2]
    assert after == 1  # ids of the dropped source are reused
    from ldd_data.validate import validate
    rep = validate(path)
    assert rep.ok, rep.problems
    assert not rep.warnings  # no shard of the failed source is left behind


def test_schema_errors_are_clear(tmp_path, rng):
    with TrajectoryWriter(tmp_path / "ds", fields=ALL_FIELDS) as w:
        e = make_episode(rng, 3)
        e.steps["tty_chars"] = e.steps["tty_chars"][:, :10]
        with pytest.raises(SchemaError, match=r"tty_chars has shape \(3, 10, 80\)"):
            w.add_episode(e)
        e = make_episode(rng, 3)
        e.steps["message"] = e.steps["message"][:2]
        with pytest.raises(SchemaError, match="one common length"):
            w.add_episode(e)
        e = make_episode(rng, 3)
        e.steps["action_source"] = "guessed"
        with pytest.raises(SchemaError, match="action_source 'guessed'"):
            w.add_episode(e)
        e = make_episode(rng, 3, logged=False)
        e.steps["action_source"] = "logged"
        with pytest.raises(SchemaError, match="exactly where action is null"):
            w.add_episode(e)
        e = make_episode(rng, 3)
        e.steps["bogus"] = [1, 2, 3]
        with pytest.raises(SchemaError, match="unknown step fields"):
            w.add_episode(e)
        h = w.begin_episode("x")
        with pytest.raises(WriterError, match="at least one"):
            h.finish()
        with pytest.raises(WriterError, match="still open"):
            w.begin_episode("y")
        h.abort()
        w.add_episode(make_episode(rng, 2, logged=False))
        e = make_episode(rng, 2, logged=False)
        e.steps["action_source"] = ["pseudo:idm-v1", "pseudo:idm-v1"]
        e.steps["action"] = [3, 4]
        w.add_episode(e)
    ds = ldd_data.open(tmp_path / "ds")
    assert ds.num_episodes == 2  # the bad ones left nothing
    assert ds.episode(1)["action_source"] == ["pseudo:idm-v1"] * 2
    with pytest.raises(SchemaError, match="reserved"):
        FieldSpec("done", "bool")
    with pytest.raises(SchemaError, match="dtype"):
        FieldSpec("x", "complex64")


def test_one_writer_at_a_time(tmp_path, rng):
    import subprocess
    import sys
    w = TrajectoryWriter(tmp_path / "ds", fields=ALL_FIELDS)
    with pytest.raises(ldd_data.DatasetError, match="being written by process"):
        TrajectoryWriter(tmp_path / "ds")
    code = f"import ldd_data\nldd_data.TrajectoryWriter({str(tmp_path / 'ds')!r})\n"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode != 0 and "being written by process" in r.stderr
    w.close()
    TrajectoryWriter(tmp_path / "ds").close()  # released on close
    (tmp_path / "ds" / ".writer.lock").write_text("999999999")  # a dead writer's lock is taken over
    TrajectoryWriter(tmp_path / "ds").close()


def test_manifest_is_declared_json(tmp_path, rng):
    with TrajectoryWriter(tmp_path / "ds", fields=ALL_FIELDS, name="demo") as w:
        w.add_episode(make_episode(rng, 4))
    m = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    assert m["format"] == "ldd-trajectories" and m["format_version"] == ldd_data.FORMAT_VERSION
    assert m["name"] == "demo" and m["created_by"]["tool"] == "ldd"
    assert [f["name"] for f in m["fields"]] == [f.name for f in ALL_FIELDS]
    assert {f["kind"] for f in m["fields"]} == {"grid", "text", "scalar", "action"}
    for rel, info in m["files"].items():
        assert (tmp_path / "ds" / rel).stat().st_size == info["bytes"] and len(info["sha256"]) == 64
    assert any(r.endswith("steps.parquet") for r in m["files"])
    assert any("/arrays.zarr/tty_chars/" in r for r in m["files"])


def test_absorb_merges_worker_datasets(tmp_path, rng):
    from ldd_data.validate import validate
    main_eps = [make_episode(rng, n) for n in (5, 8)]
    w1_eps = [make_episode(rng, n, split="test") for n in (3, 40, 1)]
    w2_eps = [make_episode(rng, n) for n in (12,)]
    for name, eps, tag in (("w1", w1_eps, "a"), ("w2", w2_eps, "b")):
        with TrajectoryWriter(tmp_path / name, fields=ALL_FIELDS, shard_bytes=40_000) as w:
            for i, e in enumerate(eps):
                with w.source(tag * 63 + str(i), path=f"{name}/{i}"):
                    w.add_episode(e)
    with TrajectoryWriter(tmp_path / "main", fields=ALL_FIELDS) as w:
        for e in main_eps:
            w.add_episode(e)
        w.commit()
        commits = w.manifest["commit"]
        r = w.absorb(tmp_path / "w1", tmp_path / "w2")
        assert w.manifest["commit"] == commits + 1  # one manifest merge for both
        with pytest.raises(WriterError, match="already in"):
            w.absorb(tmp_path / "w1")
        last = w.add_episode(make_episode(rng, 2))
    assert (r["episodes"], r["steps"], r["sources"]) == (4, 56, 4) and r["shards"] > 2
    assert (tmp_path / "w1").exists() and (tmp_path / "w2").exists()
    ds = ldd_data.open(tmp_path / "main")
    assert ds.episode_ids() == [0, 1, 2, 3, 4, 5, 6] and last == 6
    for eid, e in enumerate(main_eps + w1_eps + w2_eps):
        assert_episode_equal(e, ds.episode(eid))
    assert ds.episode_info(3)["source_path"] == "a/b.ttyrec" and ds.episode_info(3)["split"] == "test"
    assert ds.manifest["sources"]["a" * 63 + "1"]["path"] == "w1/1"
    assert ds.manifest["counts"]["splits"]["test"] == {"episodes": 3, "steps": 44}
    assert ds.manifest["stats"]["steps"]["cursor"]["count"] == 2 * ds.num_steps
    rep = validate(tmp_path / "main")
    assert rep.ok and not rep.warnings, rep.problems
    other = [FieldSpec("x", "uint8", (2,))]
    with TrajectoryWriter(tmp_path / "odd", fields=other):
        pass
    with TrajectoryWriter(tmp_path / "w3", fields=ALL_FIELDS) as w:
        w.add_episode(make_episode(rng, 3))
    with TrajectoryWriter(tmp_path / "main") as w:
        before = w.manifest["counts"]["episodes"]
        with pytest.raises(WriterError, match="fields differ"):
            w.absorb(tmp_path / "w3", tmp_path / "odd")  # the usable one is not kept either
        assert w.manifest["counts"]["episodes"] == before
        w.absorb(tmp_path / "w3", remove=True)
    assert not (tmp_path / "w3").exists() and ldd_data.open(tmp_path / "main").num_episodes == 8
    assert validate(tmp_path / "main").ok


def test_masked_arrays_and_arrow_arrays_are_accepted(tmp_path, rng):
    e = make_episode(rng, 4, logged=False)
    e.steps["action"] = np.ma.masked_array([5, 0, 7, 0], mask=[False, True, False, True])
    e.steps["action_source"] = np.array(["logged", "none", "pseudo:idm", "none"], dtype=object)
    e.steps["reward"] = np.ma.masked_invalid(np.array([1.0, np.nan, 2.0, np.nan]))
    e.steps["hp"] = __import__("pyarrow").array([1, None, 3, None])
    with TrajectoryWriter(tmp_path / "ds", fields=ALL_FIELDS) as w:
        w.add_episode(e)
    cols, _ = ldd_data.open(tmp_path / "ds").read(0, 4)
    assert cols["action"].to_pylist() == [5, None, 7, None]
    assert cols["action_source"].to_pylist() == ["logged", "none", "pseudo:idm", "none"]
    assert cols["reward"].to_pylist() == [1.0, None, 2.0, None]
    assert cols["hp"].to_pylist() == [1, None, 3, None]
