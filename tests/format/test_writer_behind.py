"""Shards written behind the caller (the writer's thread): a commit lists a source only with all of
its steps, a rollback waits for the shard it drops, a failed write loses nothing committed, and the
files are the same as when every shard is written in the caller's thread."""
import errno
import hashlib
import json
import time

import numpy as np
import pytest

import ldd_data
from ldd_data import Episode, FieldSpec, TrajectoryWriter
from ldd_data.format import writer as writer_module
from ldd_data.format.files import WriteFailed
from ldd_data.sources.report import is_write_error
from ldd_data.validate import validate

FIELDS = [FieldSpec("tty_chars", "uint8", (6, 10)), FieldSpec("message", "string", (), "text")]
# source i: 1 + i % 3 episodes; sources 7 and 9 are larger than a shard (they flush shards of their
# own), and source 9 fails before its last episode
LENGTHS = {i: [40 + 13 * ((i + p) % 5) for p in range(1 + i % 3)] for i in range(14)}
LENGTHS[7], LENGTHS[9] = [900, 700], [900, 700, 100]


def key(i):
    return hashlib.sha256(str(i).encode()).hexdigest()


def add_source(w, i, fail_after=None):
    with w.source(key(i), path=f"src/{i}"):
        for p, n in enumerate(LENGTHS[i]):
            if fail_after is not None and p == fail_after:
                raise ValueError(f"source {i} is damaged")
            w.add_episode(Episode(steps={"tty_chars": np.full((n, 6, 10), (i + p) % 256, np.uint8),
                                         "message": [f"{i}:{p}:{t}" for t in range(n)]},
                                  source="test", metadata={"i": i, "part": p}))


def committed_view(path):
    """What a reader sees now: {source index: episode parts}; every listed shard's episodes belong
    to a listed source, and every listed source has all its episodes."""
    m = json.loads((path / "manifest.json").read_text())
    ds = ldd_data.open(path)
    listed = {v["path"] for v in m["sources"].values()}
    seen: dict[int, list[int]] = {}
    for e in ds.episode_ids():
        info = ds.episode_info(e)
        i = info["metadata"]["i"]
        assert f"src/{i}" in listed, f"episode of source {i} committed before its source"
        assert len(ds.episode(e)["message"]) == LENGTHS[i][info["metadata"]["part"]]
        seen.setdefault(i, []).append(info["metadata"]["part"])
    for path_ in listed:
        i = int(path_.split("/")[1])
        assert sorted(seen.get(i, [])) == list(range(len(LENGTHS[i]))), f"source {i} listed, not whole"
    return seen


@pytest.fixture
def slow_writes(monkeypatch):
    """Each shard takes a while to write, so the caller really runs ahead of the writer's thread."""
    real = writer_module.write_shard

    def slow(*args):
        time.sleep(0.03)
        return real(*args)
    monkeypatch.setattr(writer_module, "write_shard", slow)


def test_sources_commit_whole_while_shards_are_written_behind(tmp_path, slow_writes):
    views, waiting = [], []
    with TrajectoryWriter(tmp_path / "behind", fields=FIELDS, shard_bytes=20_000) as w:
        for i in range(14):
            if i == 9:  # a failing source after a flush of its own: its shard is dropped once written
                with pytest.raises(ValueError, match="damaged"):
                    add_source(w, i, fail_after=2)
                assert not w.has_source(key(i))
                continue
            add_source(w, i)
            views.append(committed_view(tmp_path / "behind"))
            waiting.append(len(w._pending))
    final = committed_view(tmp_path / "behind")
    assert sorted(final) == [i for i in range(14) if i != 9]
    assert all(set(a) <= set(b) for a, b in zip(views, views[1:]))  # commits only add
    # a shard flushed at a source's end is committed at the next one's: a reader sees it then
    assert sum(n > 0 for n in waiting) >= 3 and len(views[-1]) < len(final)
    rep = validate(tmp_path / "behind")
    assert rep.ok and not rep.warnings, (rep.problems, rep.warnings)
    assert not (tmp_path / "behind" / "_staging").exists()

    # The same writes with every shard written in the caller's thread: the same files, byte for byte.
    with TrajectoryWriter(tmp_path / "inline", fields=FIELDS, shard_bytes=20_000, threads=False) as w:
        for i in range(14):
            if i == 9:
                with pytest.raises(ValueError):
                    add_source(w, i, fail_after=2)
                continue
            add_source(w, i)
    a, b = (json.loads((tmp_path / d / "manifest.json").read_text()) for d in ("behind", "inline"))
    assert a["files"] == b["files"] and a["counts"] == b["counts"] and a["stats"] == b["stats"]


def test_a_failed_write_behind_loses_nothing_committed_and_resumes(tmp_path, monkeypatch):
    real = writer_module.write_shard
    failing = {"on": True}

    def full_disk(root, sid, *args):
        if failing["on"] and sid == 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(root, sid, *args)
    monkeypatch.setattr(writer_module, "write_shard", full_disk)
    path = tmp_path / "ds"
    with pytest.raises(OSError, match="No space") as err:  # a full disk: its own error, as it is
        with TrajectoryWriter(path, fields=FIELDS, shard_bytes=20_000) as w:
            for i in range(14):
                add_source(w, i)
    assert is_write_error(err.value)  # an ingest stops there, as for a full disk
    before = committed_view(path)  # what was committed is whole, and only whole sources
    assert 0 < len(before) < 14
    m = json.loads((path / "manifest.json").read_text())
    assert max(s["id"] for s in m["shards"]) < 3
    listed = {f"{s['id']:06d}" for s in m["shards"]}  # the shards no manifest lists went with the writer
    assert {p.name.split("-")[-1] for p in (path / "shards").iterdir()} == listed
    assert not (path / "_staging").exists()
    failing["on"] = False
    with TrajectoryWriter(path, fields=FIELDS, shard_bytes=20_000) as w:  # resume: the rest, once each
        for i in range(14):
            if not w.has_source(key(i)):
                add_source(w, i)
    assert sorted(committed_view(path)) == list(range(14))
    rep = validate(path)
    assert rep.ok and not rep.warnings, (rep.problems, rep.warnings)


def test_after_a_failed_write_no_unit_is_taken_and_a_first_run_leaves_nothing(tmp_path, monkeypatch):
    real = writer_module.write_shard

    def broken(root, sid, *args):
        if sid == 0:
            raise OSError(errno.EIO, "Input/output error")
        return real(root, sid, *args)
    monkeypatch.setattr(writer_module, "write_shard", broken)
    path = tmp_path / "first"
    w = TrajectoryWriter(path, fields=FIELDS, shard_bytes=20_000, commit_interval=0)
    raised_at = None
    for i in range(14):
        try:
            add_source(w, i)
        except WriteFailed as e:
            raised_at = i
            assert "writing shard 0 failed" in str(e) and "Input/output" in str(e)
            break
    assert raised_at is not None
    with pytest.raises(WriteFailed):  # every unit after it is refused with the same error
        w.begin_episode("test")
    with pytest.raises(WriteFailed):
        w.close(failed=True)
    # a first run that never committed leaves no dataset, no shard and nothing staged
    assert not (path / "manifest.json").exists() and not (path / "shards").exists()
    assert not (path / "_staging").exists()


def test_a_long_source_keeps_at_most_one_shard_waiting(tmp_path, slow_writes):
    """A source many shards long: each flush waits for the shard before it, so memory stays that of
    about two shards however slow the disk."""
    waiting = []
    with TrajectoryWriter(tmp_path / "long", fields=FIELDS, shard_bytes=5_000) as w:
        with w.source(key(99), path="src/99"):
            for p in range(30):
                w.add_episode(Episode(steps={"tty_chars": np.full((90, 6, 10), p, np.uint8),
                                             "message": [f"{p}:{t}" for t in range(90)]}, source="test"))
                waiting.append(sum("job" in q and not q["job"].done() for q in w._pending))
    assert max(waiting) == 1 and len(ldd_data.open(tmp_path / "long").episode_ids()) == 30
