"""Which episodes `pretrain` trains on and which it holds out, for every split naming the ingesters
write: train on `train` whenever it exists, hold out dev (then val*, eval*, test*), and never let a
held-out episode into a training batch (checked on the batches the loop really trains and evaluates
on). The run directory records the split names (config.json) and the episode ids (episodes.json)."""
from __future__ import annotations

import json
import logging

import pytest
from click.testing import CliRunner

import ldd_data
import synthetic
from ldd_data import TrajectoryWriter
from ldd_data.sources.alfworld.alfred import SPLITS as ALFRED_SPLITS
from ldd_data.sources.touchdown.ingest import SPLITS as TOUCHDOWN_SPLITS
from ldd_envs.exits import SPLITS as EXITS_SPLITS
from ldd_envs.messenger.games import SPLITS as MESSENGER_SPLITS
from ldd_envs.rtfm.env import SPLITS as RTFM_SPLITS
from ldd_train.cli import main
from ldd_train.config import PretrainConfig
from ldd_train.data import WindowStream
from ldd_train.loops import pretrain as loop

# ALFWorld traces carry the folder of json_2.1.1 they were played from
ALFWORLD_SPLITS = ("train", "valid_seen", "valid_unseen", "valid_train")

# naming -> (the splits a dataset of it has, the split trained on, the split held out)
NAMINGS = {
    "rollouts-rtfm": (RTFM_SPLITS, "train", "dev"),
    "rollouts-two-exits": (EXITS_SPLITS, "train", "dev"),
    "touchdown": (TOUCHDOWN_SPLITS, "train", "dev"),
    "alfred": (ALFRED_SPLITS, "train", "valid_seen"),
    "alfworld": (ALFWORLD_SPLITS, "train", "valid_seen"),
    "messenger": (MESSENGER_SPLITS, "train", "val"),
    "ttyrec": (("train",), "train", None),  # ingest ttyrec writes one --split: a --holdout fraction of it
}


def make(path, splits: dict[str, int], length: int = 7) -> str:
    """A synthetic dataset with ``splits[name]`` episodes of each split, interleaved as ingests of
    several splits into one dataset leave them."""
    order = [s for k in range(max(splits.values())) for s, n in splits.items() if k < n]
    with TrajectoryWriter(path, fields=synthetic.FIELDS, name="splits") as w:
        for i, s in enumerate(order):
            ep = synthetic.episode(list(synthetic.MOVES)[i % 4], (i % 6, (2 * i) % 6), length, (3, 3))
            ep.split = s
            w.add_episode(ep)
    return str(path)


def split_ids(path) -> dict[str, set[int]]:
    ep = ldd_data.open(path).episodes
    out: dict[str, set[int]] = {}
    for i, s in zip(ep["episode_id"].to_pylist(), ep["split"].to_pylist()):
        out.setdefault(s, set()).add(i)
    return out


def cfg(dataset, out, **kw) -> PretrainConfig:
    base = dict(dataset=str(dataset), out=str(out), steps=6, batch_size=8, seq_len=3, lr=3e-3, log_every=3,
                eval_every=3, eval_batches=2, holdout=0.25, progress=False, threads=1, prefetch=0,
                model_args={"hidden": 16, "channels": 8, "text_hidden": 8},
                head_args={"hidden": 16, "coarse": 2})
    base.update(kw)
    return PretrainConfig(**base)


@pytest.fixture
def seen(monkeypatch):
    """The episode ids of every real step in the batches the loop's streams hand out (with prefetch 0,
    each one is trained or evaluated on): the training stream runs unbounded, the held-out one for
    --eval-batches batches."""
    got = {"train": set(), "eval": set()}
    inner = WindowStream.__iter__

    def recording(self):
        for batch in inner(self):
            got["train" if self.num_batches is None else "eval"].update(
                batch["episode_id"][batch["mask"]].tolist())
            yield batch

    monkeypatch.setattr(WindowStream, "__iter__", recording)
    return got


@pytest.mark.parametrize("naming", sorted(NAMINGS))
@pytest.mark.parametrize("mode", ["random", "lanes"])
def test_no_held_out_episode_is_trained_on(naming, mode, tmp_path, seen):
    names, train_split, eval_split = NAMINGS[naming]
    counts = {s: (8 if s == "train" else 3) for s in names}
    ds = make(tmp_path / "ds", counts)
    by_split = split_ids(ds)
    loop.pretrain(cfg(ds, tmp_path / "run", mode=mode))
    # what the loop really read: training batches only from the training split, never a held-out one
    held_named = set().union(*(by_split[s] for s in names if s != "train"))
    assert seen["train"] and seen["train"] <= by_split["train"] and not seen["train"] & held_named
    assert seen["eval"] and seen["eval"] <= by_split[eval_split or "train"]
    assert not seen["train"] & seen["eval"]
    # the run directory says so: split names in config.json, episode ids in episodes.json
    conf = json.loads((tmp_path / "run" / "config.json").read_text())["dataset"]
    record = json.loads((tmp_path / "run" / "episodes.json").read_text())
    train_ids, eval_ids = set(record["train"]["episode_ids"]), set(record["eval"]["episode_ids"])
    assert conf["train"] == {"split": train_split, "episodes": len(train_ids)}
    if eval_split is None:
        assert conf["eval"] == {"holdout": 0.25, "of": "train", "episodes": 2}
        assert train_ids | eval_ids == by_split["train"]
    else:
        assert conf["eval"] == {"split": eval_split, "episodes": 3}
        assert train_ids == by_split["train"] and eval_ids == by_split[eval_split]
    assert not train_ids & eval_ids
    assert seen["train"] <= train_ids and seen["eval"] <= eval_ids


def test_real_rollouts_train_dev_test(tmp_path, seen):
    """Three `ingest rollouts` of RTFM (random policy) into one dataset, splits train/dev/test."""
    from ldd_envs.rollouts import ingest_rollouts
    for split, n, seed in (("train", 6, 0), ("dev", 3, 1), ("test", 3, 2)):
        ingest_rollouts("rtfm-s1-v0", tmp_path / "ds", n, policy="random", split=split, seed=seed,
                        max_steps=10, progress=False)
    by_split = split_ids(tmp_path / "ds")
    loop.pretrain(cfg(tmp_path / "ds", tmp_path / "run", model_args={"hidden": 16}))
    conf = json.loads((tmp_path / "run" / "config.json").read_text())["dataset"]
    assert conf["train"] == {"split": "train", "episodes": 6}
    assert conf["eval"] == {"split": "dev", "episodes": 3}
    assert seen["train"] and seen["train"] <= by_split["train"]
    assert seen["eval"] and seen["eval"] <= by_split["dev"]


def test_the_issue_dataset_and_eval_split_dev(tmp_path):
    """40 train + 10 dev episodes: trained on the 40, evaluated on the 10 (it trained on 45 before); with
    --eval-split dev, config.json names the training split."""
    ds = make(tmp_path / "ds", {"train": 40, "dev": 10}, length=5)
    base = ["pretrain", "--dataset", ds, "--steps", "1", "--seq-len", "3", "--batch-size", "4",
            "--no-progress", "--threads", "1", "--eval-batches", "1", "--model-args", "hidden=16",
            "--model-args", "channels=8", "--model-args", "text_hidden=8"]
    for extra, out in (([], "a"), (["--eval-split", "dev"], "b")):
        r = CliRunner().invoke(main, [*base, *extra, "--out", str(tmp_path / out)])
        assert r.exit_code == 0, r.output
        conf = json.loads((tmp_path / out / "config.json").read_text())["dataset"]
        assert conf["train"] == {"split": "train", "episodes": 40}, extra
        assert conf["eval"] == {"split": "dev", "episodes": 10}, extra
        record = json.loads((tmp_path / out / "episodes.json").read_text())
        assert set(record["train"]["episode_ids"]) == split_ids(ds)["train"]
        assert set(record["eval"]["episode_ids"]) == split_ids(ds)["dev"]


def test_explicit_splits(tmp_path):
    ds = ldd_data.open(make(tmp_path / "ds", {"train": 4, "dev": 2, "test": 2}))
    ids = split_ids(tmp_path / "ds")
    tr, ev = loop.episode_sets(ds, cfg(tmp_path, tmp_path, eval_split="test"))
    assert (tr["split"], set(tr["episodes"]), ev["split"], set(ev["episodes"])) == \
        ("train", ids["train"], "test", ids["test"])
    tr, ev = loop.episode_sets(ds, cfg(tmp_path, tmp_path, train_split="dev"))
    assert (tr["split"], ev["split"]) == ("dev", "test")
    with pytest.raises(ValueError, match="--eval-split nope: .* no such split .*train, dev, test"):
        loop.episode_sets(ds, cfg(tmp_path, tmp_path, eval_split="nope"))
    with pytest.raises(ValueError, match="both 'dev'"):
        loop.episode_sets(ds, cfg(tmp_path, tmp_path, train_split="dev", eval_split="dev"))


def test_held_out_names_order():
    assert loop.held_out_splits(["test", "train", "valid_unseen", "val", "dev", "tests_seen", "eval"]) == \
        ["dev", "val", "valid_unseen", "eval", "test", "tests_seen"]
    assert loop.held_out_splits(["train", "train_mc", "train_sc"]) == []


def test_only_held_out_splits_needs_train_split(tmp_path):
    """dev + test and no train: which one to train on is the user's call, not a guess."""
    ds = ldd_data.open(make(tmp_path / "ds", {"dev": 3, "test": 3}))
    with pytest.raises(ValueError, match="--train-split"):
        loop.episode_sets(ds, cfg(tmp_path, tmp_path))
    tr, ev = loop.episode_sets(ds, cfg(tmp_path, tmp_path, train_split="dev"))
    assert (tr["split"], ev["split"]) == ("dev", "test")
    # splits not named as held-out and no train: all of them train, the held-out one evaluates
    ds = ldd_data.open(make(tmp_path / "ds2", {"a": 3, "b": 3, "dev": 2}))
    tr, ev = loop.episode_sets(ds, cfg(tmp_path, tmp_path))
    assert set(tr["episodes"]) == split_ids(tmp_path / "ds2")["a"] | split_ids(tmp_path / "ds2")["b"]
    assert ev["split"] == "dev"


def test_start_warnings(tmp_path, caplog):
    """No held-out episodes, and windows longer than every episode, are said at start."""
    ds = make(tmp_path / "ds", {"train": 3}, length=4)
    with caplog.at_level(logging.WARNING, logger="ldd_train.loops.pretrain"):
        loop.pretrain(cfg(ds, tmp_path / "run", holdout=0.0, seq_len=6, steps=1))
    text = caplog.text
    assert "no held-out episodes (--holdout 0.0)" in text
    assert ("windows of 7 steps (--seq-len 6 + 1) are longer than every training episode "
            "(the longest has 4)") in text
    caplog.clear()
    ds = make(tmp_path / "ds2", {"train": 3, "dev": 2}, length=9)
    with caplog.at_level(logging.WARNING, logger="ldd_train.loops.pretrain"):
        loop.pretrain(cfg(ds, tmp_path / "run2", seq_len=3, steps=1))
    assert not caplog.records, caplog.text


def test_random_holdout_is_seeded_and_disjoint(tmp_path):
    ds = ldd_data.open(make(tmp_path / "ds", {"train": 20}))
    a = loop.episode_sets(ds, cfg(tmp_path, tmp_path, holdout=0.3, seed=4))
    b = loop.episode_sets(ds, cfg(tmp_path, tmp_path, holdout=0.3, seed=4))
    assert a == b and len(a[1]["episodes"]) == 6
    assert not set(a[0]["episodes"]) & set(a[1]["episodes"])
    assert set(a[0]["episodes"]) | set(a[1]["episodes"]) == split_ids(tmp_path / "ds")["train"]


def test_start_warnings_of_the_held_out_set(tmp_path, caplog):
    """A held-out split of single-step episodes, windows longer than every held-out episode, and an empty
    held-out set are each said at start; the CLI shows them before training (not `eval: {}` silently)."""
    with TrajectoryWriter(tmp_path / "ds", fields=synthetic.FIELDS, name="splits") as w:
        for i, (split, n) in enumerate([("train", 9), ("train", 9), ("dev", 1), ("dev", 1)]):
            ep = synthetic.episode(list(synthetic.MOVES)[i % 4], (i, i), n, (3, 3))
            ep.split = split
            w.add_episode(ep)
    with caplog.at_level(logging.WARNING, logger="ldd_train.loops.pretrain"):
        loop.pretrain(cfg(tmp_path / "ds", tmp_path / "run", seq_len=3, steps=1))
    assert "the held-out episodes (split 'dev') have a single step each: nothing to evaluate" in caplog.text
    assert ("windows of 4 steps (--seq-len 3 + 1) are longer than every held-out episode (the longest has 1)"
            in caplog.text)
    ds = make(tmp_path / "ds2", {"train": 1}, length=5)  # one episode: nothing to hold out
    # through the command (whose logging goes to stderr): the warning comes before the result
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="ldd_train.loops.pretrain"):
        r = CliRunner().invoke(main, ["pretrain", "--dataset", ds, "--steps", "1", "--seq-len", "3",
                                      "--batch-size", "2", "--threads", "1", "--no-progress",
                                      "--model-args", "hidden=16", "--model-args", "channels=8",
                                      "--model-args", "text_hidden=8", "--out", str(tmp_path / "run2")])
    assert r.exit_code == 0, r.output
    assert "no held-out episodes (--holdout 0.1): the run reports no evaluation" in caplog.text
    assert '"eval": {}' in r.output
