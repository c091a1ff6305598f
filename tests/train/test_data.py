from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import ldd_data
from ldd_train.data import PAD_ID, UNK_ID, Vocab, WindowStream, build_vocab, load_vocab, shard_index, tokenize


@pytest.fixture(scope="module")
def rtfm(tmp_path_factory):
    from ldd_envs.rollouts import ingest_rollouts
    out = tmp_path_factory.mktemp("rtfm") / "ds"
    ingest_rollouts("rtfm-s1-v0", out, 30, policy="expert", progress=False)
    return out


@pytest.fixture(scope="module")
def nethack(tmp_path_factory):
    from ldd_data.sources.nethack.record import record
    from ldd_data.sources.nethack.recordings import ingest_ttyrec
    base = tmp_path_factory.mktemp("nh")
    record(base / "rec", 3, "walk", 0, 200, progress=False)
    ingest_ttyrec([base / "rec"], base / "ds", progress=False)
    return base / "ds"


def batches(stream, n=None):
    out = []
    for b in stream:
        out.append(b)
        if n is not None and len(out) == n:
            break
    return out


def check_against_steps(ds, batch, fields):
    B, T = batch["mask"].shape
    for b in range(B):
        for j in range(T):
            if not batch["mask"][b, j]:
                assert batch["episode_id"][b, j] == -1
                continue
            e, t = int(batch["episode_id"][b, j]), int(batch["t"][b, j])
            ref = ds.window(e, t, 1)
            last = t == ds.episode_info(e)["length"] - 1
            assert bool(batch["done"][b, j]) == bool(ref["done"][0]) == last
            for f in fields:
                assert np.array_equal(batch[f][b, j].numpy(), ref[f][0]), (f, e, t)


def test_lanes_shapes_contents_and_done(nethack):
    ds = ldd_data.open(nethack)
    s = WindowStream(nethack, 2, 64, fields=["tty_chars", "tty_cursor", "hp", "message"], epochs=1, seed=3)
    bs = batches(s)
    b0 = bs[0]
    assert b0["tty_chars"].shape == (2, 64, 24, 80) and b0["tty_chars"].dtype == torch.uint8
    assert b0["tty_cursor"].shape == (2, 64, 2) and b0["hp"].shape == (2, 64)
    assert b0["message"].shape == (2, 64, 32) and b0["message"].dtype == torch.int64
    assert b0["done"].dtype == torch.bool and b0["episode_id"].dtype == torch.int64
    # lane 0's first window is a Dataset.steps slice of its first episode
    e, t = int(b0["episode_id"][0, 0]), int(b0["t"][0, 0])
    assert t == 0
    ref = ds.window(e, 0, 64)
    assert np.array_equal(b0["tty_chars"][0].numpy(), ref["tty_chars"])
    for b in bs[:4] + bs[-2:]:
        check_against_steps(ds, b, ["tty_chars", "tty_cursor", "hp"])
    # each lane reads episodes back to back: after a done the next step is t=0 of another episode
    seen_pairs = set()
    for lane in range(2):
        ep = torch.cat([b["episode_id"][lane] for b in bs]).numpy()
        tt = torch.cat([b["t"][lane] for b in bs]).numpy()
        dn = torch.cat([b["done"][lane] for b in bs]).numpy()
        valid = ep >= 0
        ep, tt, dn = ep[valid], tt[valid], dn[valid]
        for i in range(1, len(ep)):
            if dn[i - 1]:
                assert tt[i] == 0 and ep[i] != ep[i - 1]
            else:
                assert ep[i] == ep[i - 1] and tt[i] == tt[i - 1] + 1
        seen_pairs |= set(zip(ep.tolist(), tt.tolist()))
    assert len(seen_pairs) == ds.num_steps  # one epoch: every step exactly once
    assert sum(int(b["mask"].sum()) for b in bs) == ds.num_steps


def test_random_windows_within_episodes(rtfm):
    ds = ldd_data.open(rtfm)
    s = WindowStream(rtfm, 8, 4, mode="random", num_batches=5, seed=1, fields=["symbols", "inventory"])
    bs = batches(s)
    assert len(bs) == 5
    for b in bs:
        check_against_steps(ds, b, ["symbols"])
        for r in range(8):
            ids = b["episode_id"][r][b["mask"][r]]
            assert (ids == ids[0]).all()  # never crosses an episode
            assert b["mask"][r, 0]


def test_drop_and_episode_text(rtfm):
    s = WindowStream(rtfm, 2, 4, drop=("inventory",), episode_text=("manual", "task"), num_batches=1)
    b = next(iter(s))
    assert "inventory" not in b and "symbols" in b and "action" in b
    ds = ldd_data.open(rtfm)
    e = int(b["episode_id"][0, 0])
    info = ds.episode_info(e)
    assert s.vocabs["task"].decode(b["task"][0, 0].tolist()) == " ".join(tokenize(info["task"]))
    assert b["manual"].shape == (2, 4, 256)
    s2 = WindowStream(rtfm, 2, 4, drop=("inventory", "manual"), episode_text=("manual",), num_batches=1)
    assert "manual" not in next(iter(s2))
    with pytest.raises(KeyError):
        WindowStream(rtfm, 2, 4, drop=("nope",))


def test_tokenizer_round_trip():
    v = Vocab(["you", "see", "here", "a", "scroll"])
    ids = v.encode("You see here a Scroll.--More--", 8)
    assert ids.dtype == np.int64 and ids.shape == (8,)
    assert ids[:5].tolist() == [2, 3, 4, 5, 6] and ids[5] == UNK_ID and (ids[6:] == PAD_ID).all()
    assert v.decode(v.encode("you see a scroll", 8)) == "you see a scroll"
    assert v.encode("you see here", 2).tolist() == [2, 3]
    assert (v.encode(None, 3) == 0).all()
    assert tokenize("Hello, WORLD_1!") == ["hello", "world_1"]


def test_vocab_build_cache_rebuild(rtfm, tmp_path, monkeypatch):
    import shutil
    ds_path = tmp_path / "ds"
    shutil.copytree(rtfm, ds_path)
    ds = ldd_data.open(ds_path)
    v = load_vocab(ds, "task")
    assert v.path == ds_path / "cache" / "vocab-task-v1-min1-maxall.json"
    words = {w for s in ds.episodes["task"].to_pylist() for w in tokenize(s)}
    assert set(v.itos[2:]) == words
    d = json.loads(v.path.read_text())
    assert d["version"] == 1 and d["pattern"] == r"\w+"
    # cached: a doctored cache file is read back as is
    d["tokens"] = d["tokens"] + ["zzcached"]
    v.path.write_text(json.dumps(d))
    assert "zzcached" in load_vocab(ldd_data.open(ds_path), "task").stoi
    # the manifest changes -> rebuilt
    m = json.loads((ds_path / "manifest.json").read_text())
    m["updated_at"] = "2099-01-01T00:00:00Z"
    (ds_path / "manifest.json").write_text(json.dumps(m))
    v2 = load_vocab(ldd_data.open(ds_path), "task")
    assert "zzcached" not in v2.stoi and set(v2.itos[2:]) == words
    # other settings -> rebuilt, not the cached one
    assert len(load_vocab(ldd_data.open(ds_path), "task", max_size=4)) == 4
    # dataset not writable (here: its cache dir cannot be made) -> user cache dir
    monkeypatch.setenv("LDD_CACHE", str(tmp_path / "usercache"))
    shutil.rmtree(ds_path / "cache")
    (ds_path / "cache").write_text("not a directory")
    v3 = load_vocab(ldd_data.open(ds_path), "inventory")
    assert v3.path is not None and str(v3.path).startswith(str(tmp_path / "usercache"))
    assert load_vocab(ldd_data.open(ds_path), "inventory").path == v3.path
    # step-text vocab counts every step's words
    inv = build_vocab(ds, "inventory")
    words = {w for s in ds.steps(0, ds.num_steps, ["inventory"])["inventory"] for w in tokenize(s)}
    assert set(inv.itos[2:]) == words


def same(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("mode", ["lanes", "random"])
def test_seeded_order_and_resume(rtfm, mode):
    kw = dict(batch_size=3, seq_len=5, mode=mode, seed=7, episode_text=("task",), num_batches=25)
    full = batches(WindowStream(rtfm, **kw))
    again = batches(WindowStream(rtfm, **kw))
    assert len(full) == 25 and all(same(a, b) for a, b in zip(full, again))
    other = batches(WindowStream(rtfm, **{**kw, "seed": 8}))
    assert not all(same(a, b) for a, b in zip(full, other))
    for prefetch in (0, 2):
        s = WindowStream(rtfm, **kw, prefetch=prefetch)
        first = batches(s, 9)
        state = json.loads(json.dumps(s.state_dict()))  # serialisable
        r = WindowStream(rtfm, **kw, prefetch=prefetch)
        r.load_state_dict(state)
        rest = batches(r)
        assert len(first) + len(rest) == 25
        assert all(same(a, b) for a, b in zip(first + rest, full))
    with pytest.raises(ValueError):
        WindowStream(rtfm, **{**kw, "seed": 9}).load_state_dict(state)


def test_lanes_multi_epoch_resume(rtfm):
    kw = dict(batch_size=4, seq_len=8, seed=2, epochs=3)
    full = batches(WindowStream(rtfm, **kw))
    s = WindowStream(rtfm, **kw)
    first = batches(s, 30)
    r = WindowStream(rtfm, **kw)
    r.load_state_dict(s.state_dict())
    rest = batches(r)
    assert all(same(a, b) for a, b in zip(first + rest, full)) and len(first) + len(rest) == len(full)
    assert sum(int(b["mask"].sum()) for b in full) == 3 * ldd_data.open(rtfm).num_steps


def episodes_seen(stream):
    return {int(e) for b in stream for e in b["episode_id"].flatten() if e >= 0}


def test_rank_sharding_disjoint_and_covering(rtfm):
    all_ids = set(ldd_data.open(rtfm).episode_ids())
    seen = [episodes_seen(WindowStream(rtfm, 2, 6, rank=r, world_size=3, epochs=1)) for r in range(3)]
    assert set().union(*seen) == all_ids
    assert sum(len(s) for s in seen) == len(all_ids)
    assert shard_index(1, 2, 1, 2) == (3, 4)


def test_worker_sharding_dataloader(rtfm):
    all_ids = set(ldd_data.open(rtfm).episode_ids())
    per = []
    for rank in range(2):
        s = WindowStream(rtfm, 2, 6, rank=rank, world_size=2, epochs=1, prefetch=0)
        dl = torch.utils.data.DataLoader(s, batch_size=None, num_workers=2,
                                         multiprocessing_context="fork")
        per.append(episodes_seen(dl))
        for w in range(2):  # what each worker reads is its own shard
            assert set(s.shard_episode_ids(*shard_index(rank, 2, w, 2))) <= per[-1]
    assert per[0].isdisjoint(per[1]) and per[0] | per[1] == all_ids
    shards = [set(WindowStream(rtfm, 1, 1).shard_episode_ids(k, 4)) for k in range(4)]
    assert sum(len(x) for x in shards) == len(all_ids) and set().union(*shards) == all_ids


def test_hub_folder(rtfm, tmp_path):
    from ldd_data.hub import export_hf
    out = tmp_path / "hub"
    export_hf(ldd_data.open(rtfm), out)
    a = batches(WindowStream(rtfm, 2, 4, seed=1, num_batches=4, fields=["symbols", "inventory"]))
    b = batches(WindowStream(out, 2, 4, seed=1, num_batches=4, fields=["symbols", "inventory"]))
    assert all(same(x, y) for x, y in zip(a, b))


def test_text_ids_equal_per_string_encoding(nethack, rtfm):
    """Dictionary-encoded text (ids per distinct string, one token table) gives the token ids the
    per-step path gives: Vocab.encode of each step's string."""
    for path, fields in ((nethack, ["message", "status", "tty_cursor"]), (rtfm, ["inventory"])):
        ds = ldd_data.open(path)
        s = WindowStream(path, 3, 16, fields=fields, epochs=1, seed=4)
        text = [f for f in fields if f in s.text_fields]
        n = 0
        for b in s:
            for r in range(3):
                for j in range(16):
                    if not b["mask"][r, j]:
                        for f in text:
                            assert (b[f][r, j] == 0).all()
                        continue
                    ref = ds.window(int(b["episode_id"][r, j]), int(b["t"][r, j]), 1, fields=text)
                    for f in text:
                        want = s.vocabs[f].encode(ref[f][0], s.text_len)
                        assert b[f][r, j].tolist() == want.tolist(), (f, ref[f][0])
                        n += 1
        assert n > 0


@pytest.mark.parametrize("numba", [True, False])
def test_encode_table_equals_encode(monkeypatch, numba):
    from ldd_train.data import vocab as vocab_mod
    monkeypatch.setattr(vocab_mod, "HAVE_NUMBA", numba and vocab_mod.HAVE_NUMBA)
    v = Vocab(["you", "see", "a", "x_1", "élven", "42", "You"])  # "You" is never produced
    texts = ["", None, "You see A x_1!", "\x00you", "see\x00a", "ÉLVEN a", "a " * 50, "42 T:42",
             "nothing known", "Σ you", "x_1x_1 x_1", "YOU\nsee"] * 3
    for L in (1, 4, 32):
        got = v.encode_table(texts, L)
        want = np.stack([v.encode(t, L) for t in texts])
        assert got.dtype == np.int64 and np.array_equal(got, want), L
        assert np.array_equal(v.encode_many(texts, L), want)
    assert v.encode_table([], 3).shape == (0, 3)
    assert v.encode_table(texts, 4, np.uint16).dtype == np.uint16


def test_vocab_settings_through_the_stream(rtfm, tmp_path):
    import shutil
    from ldd_train.data.vocab import cache_name
    ds_path = tmp_path / "ds"
    shutil.copytree(rtfm, ds_path)
    ds = ldd_data.open(ds_path)
    full = load_vocab(ds, "inventory")
    small = WindowStream(ds_path, 2, 4, fields=["inventory"], vocab_max_size=6, num_batches=1)
    assert len(small.vocabs["inventory"]) == 6
    assert small.vocabs["inventory"].itos[2:] == full.itos[2:6]  # the most frequent
    b = next(iter(small))
    assert int(b["inventory"].max()) < 6
    rare = WindowStream(ds_path, 2, 4, fields=["inventory"], vocab_min_count=10 ** 9, num_batches=1)
    assert len(rare.vocabs["inventory"]) == 2
    assert set(next(iter(rare))["inventory"].unique().tolist()) <= {PAD_ID, UNK_ID}
    # each setting has its own cache file, and each is read back, not rebuilt
    names = {p.name for p in (ds_path / "cache").iterdir()}
    expected = {cache_name("inventory"), cache_name("inventory", 1, 6),
                cache_name("inventory", 10 ** 9, None)}
    assert expected <= names
    assert cache_name("inventory", 2, 6) == "vocab-inventory-v1-min2-max6.json"
    for mc, ms in ((1, None), (1, 6)):
        p = ds_path / "cache" / cache_name("inventory", mc, ms)
        d = json.loads(p.read_text())
        assert d["min_count"] == mc and d["max_size"] == ms
        d["tokens"] = d["tokens"] + ["zzcached"]
        p.write_text(json.dumps(d))
        assert "zzcached" in load_vocab(ldd_data.open(ds_path), "inventory", min_count=mc, max_size=ms).stoi
    counts = {}
    for s in ds.steps(0, ds.num_steps, ["inventory"])["inventory"]:
        for w in tokenize(s):
            counts[w] = counts.get(w, 0) + 1
    mid = sorted(counts.values())[len(counts) // 2]
    v = load_vocab(ds, "inventory", min_count=mid)
    assert set(v.itos[2:]) == {w for w, c in counts.items() if c >= mid}
    with pytest.raises(ValueError):
        load_vocab(ds, "inventory", min_count=0)
    with pytest.raises(ValueError):
        WindowStream(ds_path, 2, 4, fields=["inventory"], vocab_max_size=1)


def test_resume_exact_with_text_and_small_cache(nethack):
    kw = dict(batch_size=3, seq_len=7, seed=5, fields=["tty_chars", "message", "status"], num_batches=30)
    full = batches(WindowStream(nethack, **kw))
    s = WindowStream(nethack, **kw)
    first = batches(s, 11)
    r = WindowStream(nethack, **kw)
    r.load_state_dict(json.loads(json.dumps(s.state_dict())))
    rest = batches(r)
    assert len(first) + len(rest) == 30 and all(same(a, b) for a, b in zip(first + rest, full))


@pytest.fixture(scope="module")
def multishard(tmp_path_factory):
    from ldd_data import TrajectoryWriter
    from tests.conftest import ALL_FIELDS, make_episode
    rng = np.random.default_rng(11)
    out = tmp_path_factory.mktemp("ms") / "ds"
    with TrajectoryWriter(out, fields=ALL_FIELDS, shard_bytes=60_000) as w:
        for n in (5, 70, 1, 140, 33, 69, 90, 12):
            w.add_episode(make_episode(rng, n))
    assert len(ldd_data.open(out).shards) > 2
    return out


MS_FIELDS = ["tty_chars", "symbols", "cursor", "hp", "message"]


@pytest.mark.parametrize("mode", ["lanes", "random"])
def test_decode_threads_give_identical_batches_and_resume(multishard, mode):
    kw = dict(batch_size=3, seq_len=16, mode=mode, seed=4, fields=MS_FIELDS, num_batches=40, epochs=3)
    serial = batches(WindowStream(multishard, **kw, decode_threads=0))
    assert len(serial) > 10
    for threads in (1, 2):
        for prefetch in (0, 2):
            par = batches(WindowStream(multishard, **kw, decode_threads=threads, prefetch=prefetch))
            assert len(par) == len(serial) and all(same(a, b) for a, b in zip(par, serial))
            s = WindowStream(multishard, **kw, decode_threads=threads, prefetch=prefetch)
            first = batches(s, 9)
            r = WindowStream(multishard, **kw, decode_threads=threads, prefetch=prefetch)
            r.load_state_dict(json.loads(json.dumps(s.state_dict())))
            rest = batches(r)
            assert len(first) + len(rest) == len(serial)
            assert all(same(a, b) for a, b in zip(first + rest, serial))


@pytest.mark.parametrize("how", ["crc", "zstd"])
def test_decode_thread_error_reaches_the_consumer(multishard, tmp_path, how):
    """A corrupt chunk met on a decode thread: the consumer gets every batch before it, as the
    serial stream does, then the same error naming the file."""
    import shutil
    from ldd_data import DatasetError
    from tests.format.test_read_into import corrupt_chunk
    p = tmp_path / "ds"
    shutil.copytree(multishard, p)
    ds = ldd_data.open(p)
    k = max(range(len(ds.shards)), key=lambda k: ds.shards[k]["steps"])
    a = ds.array(k, "tty_chars")
    a._open()
    (off, n), shard = (int(v) for v in a._index[1]), a.file
    a.close()
    corrupt_chunk(shard, off, n, how)
    kw = dict(batch_size=2, seq_len=16, seed=1, fields=MS_FIELDS, shuffle=False)
    got = {}
    for threads in (0, 2):
        seen = []
        msg = "fails its crc32c check" if how == "crc" else "does not decompress"
        with pytest.raises(DatasetError, match=rf"arrays.zarr/tty_chars/c/0/0/0: chunk 1 {msg}") as e:
            for b in WindowStream(p, **kw, decode_threads=threads):
                seen.append(b)
        assert str(shard) in str(e.value)  # the file, in its shard's directory
        got[threads] = seen
    assert len(got[0]) == len(got[2]) > 0 and all(same(a, b) for a, b in zip(got[0], got[2]))
