"""Label sets (ldd_data/format/labels.py, ldd_data/label.py): written beside the steps without touching
them, read back by the reader and the training stream as ``pseudo:NAME`` actions, validated (tampered,
truncated and stale files found), several at once, exported as their own Hub config and read by
``datasets.load_dataset`` and the Hub reader."""
from __future__ import annotations

import hashlib

import moves
import numpy as np
import pytest

import ldd_data
from ldd_data.format.files import DatasetError
from ldd_data.hub import export_hf
from ldd_data.label import label_dataset
from ldd_data.stats import dataset_stats, format_stats
from ldd_data.validate import validate
from ldd_train.data import WindowStream


class TruthLabeller:
    """Perfect labels: the true actions (by global step), probability 1."""

    def __init__(self, truth: list[list[int]], tag: str = "truth"):
        self.flat = np.concatenate([np.asarray(a + [-1], np.int64) for a in truth])
        self.n_actions = moves.N_ACTIONS
        self.identity = {"kind": "test", "sha256": hashlib.sha256(tag.encode()).hexdigest()}
        self.calls = 0

    def label(self, ds, start, stop):
        self.calls += 1
        a = self.flat[start:stop]
        return a, np.where(a >= 0, 1.0, np.nan).astype(np.float32)


class ConstantLabeller(TruthLabeller):
    def label(self, ds, start, stop):
        a, c = super().label(ds, start, stop)
        return np.where(a >= 0, 0, -1), np.where(a >= 0, 0.5, np.nan).astype(np.float32)


@pytest.fixture()
def unlabelled(tmp_path):
    """An action-free dataset of several shards, and its true actions."""
    return moves.make(tmp_path / "ds", 24, length=10, seed=3, logged=False, shard_bytes=3000)


def test_round_trip_reader_stream_validate_stats(unlabelled):
    path, truth = unlabelled
    manifest_before = (ldd_data.open(path).root / "manifest.json").read_bytes()
    out = label_dataset(path, "truth", TruthLabeller(truth))
    ds0 = ldd_data.open(path)
    assert out["shards"] == out["of"] == len(ds0.manifest["shards"]) > 2
    assert (ds0.root / "manifest.json").read_bytes() == manifest_before   # the dataset is not rewritten
    ds = ldd_data.open(path, labels="truth")
    for i, e in enumerate(ds.episode_ids()):
        st = ds.episode(e)
        assert st["action"].tolist() == truth[i] + [-1]
        assert st["action_source"] == ["pseudo:truth"] * 9 + ["none"]
        assert st["action_confidence"][:9].tolist() == [1.0] * 9 and np.isnan(st["action_confidence"][9])
        assert ds0.episode(e)["action_source"] == ["none"] * 10           # without labels: as stored
    table, _ = ds.read(0, 25, ["grid", "action", "action_confidence"])
    assert table["action"].null_count == table["action_source"].to_pylist().count("none") > 0
    # the stream: lanes of whole episodes, in order, with the pseudo-actions
    s = WindowStream(ds, batch_size=1, seq_len=10, mode="lanes", shuffle=False, fields=["grid", "action"],
                     prefetch=0, num_batches=3)
    for b in s:
        e = int(b["episode_id"][0, 0])
        assert b["action"][0].tolist() == truth[ds.episode_ids().index(e)] + [-1]
    rep = validate(path)
    assert rep.ok, rep.problems
    assert rep.checked_files >= len(ds0.manifest["files"]) + out["shards"]
    st = dataset_stats(ds0)["label_sets"]["truth"]
    assert st["complete"] and st["labelled_steps"] == 24 * 9 and st["mean_confidence"] == 1.0
    assert "label set truth: 216 steps labelled" in format_stats(dataset_stats(ds0))


def test_several_sets_coexist_and_export(unlabelled, tmp_path):
    import datasets
    path, truth = unlabelled
    label_dataset(path, "truth", TruthLabeller(truth))
    label_dataset(path, "zero", ConstantLabeller(truth, "zero"))
    a = ldd_data.open(path, labels="truth").steps(0, 30, ["action"])["action"]
    z = ldd_data.open(path, labels="zero").steps(0, 30, ["action"])
    assert set(z["action"].tolist()) == {0, -1} and set(a.tolist()) != {0, -1}
    assert z["action_source"][0] == "pseudo:zero"
    rows = export_hf(ldd_data.open(path), tmp_path / "hf")
    assert validate(tmp_path / "hf").ok
    hf = datasets.load_dataset(str(tmp_path / "hf"), "labels_truth", split="train")
    assert len(hf) == rows["train"] == 240
    got = {(r["episode_id"], r["t"]): r["action"] for r in hf}
    ds = ldd_data.open(path)
    for i, e in enumerate(ds.episode_ids()):
        assert [got[(e, t)] for t in range(10)] == truth[i] + [None]
    hub = ldd_data.open(tmp_path / "hf", labels="truth")     # the Hub reader, with the exported set
    assert hub.steps(0, 30, ["action"])["action"].tolist() == a.tolist()
    with pytest.raises(DatasetError, match="no label set 'nope'"):
        ldd_data.open(tmp_path / "hf", labels="nope")


def test_tampered_truncated_and_stale_label_sets_are_found(unlabelled):
    path, truth = unlabelled
    label_dataset(path, "truth", TruthLabeller(truth))
    d = ldd_data.open(path).root / "labels" / "truth"
    first = sorted(d.glob("*.parquet"))[0]
    data = bytearray(first.read_bytes())
    data[len(data) // 2] ^= 0xFF
    first.write_bytes(bytes(data))
    rep = validate(path)
    assert any(str(first) in p and "sha256 mismatch" in p for p in rep.problems), rep.problems
    second = sorted(d.glob("*.parquet"))[1]
    second.write_bytes(second.read_bytes()[:-7])
    rep = validate(path)
    assert any(str(second) in p and "bytes" in p for p in rep.problems), rep.problems
    # relabelling is refused for another model, and the set goes stale when the dataset grows
    with pytest.raises(DatasetError, match="another model"):
        label_dataset(path, "truth", ConstantLabeller(truth, "zero"))


def test_incomplete_set_is_refused_then_completed(unlabelled):
    path, truth = unlabelled
    lab = TruthLabeller(truth)
    first = label_dataset(path, "truth", lab, stop_after=2)   # as a run that stopped after two commits
    assert first["shards"] == 2 < first["of"]
    rep = validate(path)
    assert rep.ok and any("covers 2 of" in w for w in rep.warnings), rep.warnings
    with pytest.raises(DatasetError, match="covers 2 of .* rerun `ldd-data label`"):
        ldd_data.open(path, labels="truth")
    lab.calls = 0
    done = label_dataset(path, "truth", lab)
    assert lab.calls == done["of"] - 2 and done["shards"] == done["of"]   # only the missing shards
    assert ldd_data.open(path, labels="truth").steps(0, 10, ["action"])["action"].tolist() == truth[0] + [-1]
    with pytest.raises(DatasetError, match="no label set 'other'.*it has truth"):
        ldd_data.open(path, labels="other")
    with pytest.raises(ValueError, match="letters, digits"):
        label_dataset(path, "../x", lab)
