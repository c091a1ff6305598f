"""Hub export: `datasets.load_dataset` sees the same values; `ldd_data.open` reads folders and repo ids.

The Hub itself cannot be reached here: repo ids are tested through a Hugging Face cache laid out
as `huggingface_hub` writes it, with HF_HUB_OFFLINE=1, which is the real lookup path minus the download.
"""
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pyarrow as pa
import pytest

import ldd_data
from ldd_data import TrajectoryWriter
from ldd_data.hub import export_hf
from tests.conftest import ALL_FIELDS, hub_cache, make_episode


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    rng = np.random.default_rng(1)
    root = tmp_path_factory.mktemp("hub")
    path = root / "ds"
    with TrajectoryWriter(path, fields=ALL_FIELDS, shard_bytes=40_000) as w:
        for n, split, logged in [(12, "train", True), (1, "test", False), (30, "train", False),
                                 (9, "test", True), (20, "dev", True)]:
            w.add_episode(make_episode(rng, n, split=split, logged=logged))
    rows = export_hf(ldd_data.open(path), root / "hf")
    return path, root / "hf", rows


def test_load_dataset_has_the_same_values(exported):
    import datasets
    path, out, rows = exported
    ds = ldd_data.open(path)
    loaded = datasets.load_dataset(str(out))
    assert set(loaded) == {"train", "test", "dev"}
    assert sum(loaded[s].num_rows for s in loaded) == ds.num_steps == 72
    assert rows == {s: loaded[s].num_rows for s in loaded}
    feats = loaded["train"].features
    assert feats["tty_chars"] == datasets.Array2D((24, 80), "uint8")
    assert feats["symbols"] == datasets.Array3D((3, 4, 2), "int16")
    for split in loaded:
        eids = ds.episode_ids(split)
        spans = [(ds.episodes["offset"][ds._row(e)].as_py(), ds.episodes["length"][ds._row(e)].as_py())
                 for e in eids]
        cols, dense = zip(*[ds.read(int(off), int(off + length)) for off, length in spans])
        want = pa.concat_tables(cols)
        got = loaded[split]
        for name in want.column_names:  # python values, nulls included
            assert got[name] == want[name].to_pylist(), (split, name)
        npy = got.with_format("numpy")
        for f in ("tty_chars", "symbols", "cursor"):
            np.testing.assert_array_equal(npy[f], np.concatenate([d[f] for d in dense]))
    eps = datasets.load_dataset(str(out), "episodes", split="test")
    assert eps["episode_id"] == ds.episode_ids("test")
    assert eps["task"] == ["défeat the órder"] * 2 and eps["split_offset"] == [0, 1]


def test_open_exported_folder_equals_native(exported):
    path, out, _ = exported
    a, b = ldd_data.open(path), ldd_data.open(out)
    assert isinstance(b, ldd_data.Dataset) and type(b).__name__ == "HubDataset"
    assert b.num_steps == a.num_steps and b.field_names == a.field_names
    for eid in a.episode_ids():
        x, y = a.episode(eid), b.episode(eid)
        for k in x:
            if isinstance(x[k], np.ndarray):
                np.testing.assert_array_equal(x[k], y[k], err_msg=k)
                assert x[k].dtype == y[k].dtype, k
            else:
                assert x[k] == y[k], k
        assert a.episode_info(eid) == {k: v for k, v in b.episode_info(eid).items() if k != "split_offset"}
    for s, e in [(0, 72), (5, 50), (11, 14), (71, 72)]:  # global ranges across splits
        np.testing.assert_array_equal(a.steps(s, e)["tty_chars"], b.steps(s, e)["tty_chars"])
        assert a.steps(s, e)["message"] == b.steps(s, e)["message"]


def test_card_declares_configs_and_splits(exported):
    import yaml
    _, out, rows = exported
    text = (out / "README.md").read_text()
    header = yaml.safe_load(text.split("---")[1])
    steps = next(c for c in header["configs"] if c["config_name"] == "steps")
    assert steps["default"] is True
    assert {d["split"] for d in steps["data_files"]} == {"train", "test", "dev"}
    info = next(c for c in header["dataset_info"] if c["config_name"] == "steps")
    assert {s["name"]: s["num_examples"] for s in info["splits"]} == rows
    assert json.loads((out / "ldd_manifest.json").read_text())["export"]["splits"] == rows


def _run(code, cache, offline=True):
    env = {**os.environ, "HF_HUB_CACHE": str(cache), "HF_HUB_OFFLINE": "1" if offline else "0"}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)


def test_open_repo_id_from_the_hub_cache_offline(exported, tmp_path):
    path, out, _ = exported
    cache = hub_cache(tmp_path, out)
    r = _run("import ldd_data\nds = ldd_data.open('ldd-test/tiny')\n"
             "e = ds.episode(2)\n"
             "print(type(ds).__name__, ds.num_steps, len(e['message']), int(e['tty_chars'].sum()))", cache)
    assert r.returncode == 0, r.stderr
    e = ldd_data.open(path).episode(2)
    assert r.stdout.split() == ["HubDataset", "72", "30", str(int(e["tty_chars"].sum()))]
    r = _run("import ldd_data\nldd_data.open('ldd-test/absent')", cache)
    assert r.returncode != 0
    assert "ldd-test/absent: not a local dataset" in r.stderr and "HF_HUB_OFFLINE" in r.stderr


def test_validate_an_exported_folder(exported, tmp_path):
    from ldd_data.validate import validate
    _, out, _ = exported
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    rep = validate(copy)
    assert rep.ok and rep.checked_files == 6, rep.problems
    victim = sorted((copy / "steps" / "train").glob("*.parquet"))[0]
    victim.write_bytes(victim.read_bytes()[:100])
    rep = validate(copy)
    assert any(str(victim) in p and "unreadable Parquet" in p for p in rep.problems), rep.problems


def test_hub_backend_declares_what_it_cannot_do(exported):
    """The fast-reading contract of `Dataset`: the Hub reader keeps the base's fallbacks and says so."""
    path, out, _ = exported
    local, hub = ldd_data.open(path), ldd_data.open(out)
    assert (local.direct_reads, local.decodes_ahead) == (True, True)
    assert (hub.direct_reads, hub.decodes_ahead) == (False, False)
    hub.set_chunk_cache(4)  # no chunk cache: ignored
    hub.set_decode_threads(0)
    with pytest.raises(ValueError, match=f"{hub.name}: HubDataset cannot decode ahead"):
        hub.set_decode_threads(2)
    hub.decode_ahead([(0, 5)], [f.name for f in hub.fields])  # a hint: nothing happens
    want, got = local.steps(0, 5), hub.steps(0, 5)
    assert set(want) == set(got)
    for k in want:  # the same values either way (NaN rewards compare equal here)
        np.testing.assert_equal(np.asarray(got[k]), np.asarray(want[k]), err_msg=k)
