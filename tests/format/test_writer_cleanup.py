"""What a writer leaves behind: nothing when its first run fails before any commit (no manifest
skeleton that a rerun or a reader takes for a dataset), no empty `_staging/` after commits."""
from __future__ import annotations

import numpy as np
import pytest

import ldd_data
from ldd_data import Episode, FieldSpec, TrajectoryWriter

FIELDS = [FieldSpec("grid", "uint8", (2, 2), "grid"), FieldSpec("caption", "string", (), "text")]


def episode(n: int = 3) -> Episode:
    return Episode(steps={"grid": np.zeros((n, 2, 2), np.uint8), "caption": ["x"] * n}, source="test")


def test_a_failed_first_run_leaves_no_skeleton(tmp_path):
    path = tmp_path / "data" / "mine"
    with pytest.raises(NameError):
        with TrajectoryWriter(path, fields=FIELDS):
            raise NameError("grids")  # the README snippet's failure of old
    assert not path.exists() and (tmp_path / "data").is_dir()
    with pytest.raises(ldd_data.DatasetError, match="no such dataset directory"):
        ldd_data.open(path)
    # also when the failure is inside a source: the source is dropped, nothing was ever committed
    with pytest.raises(ValueError):
        with TrajectoryWriter(path, fields=FIELDS) as w:
            with w.source("a" * 64, path="raw/game1.json"):
                w.add_episode(episode())
                raise ValueError("bad game")
    assert not path.exists()
    # the rerun then creates it as new, and a source written once is skipped by has_source
    for _ in range(2):
        with TrajectoryWriter(path, fields=FIELDS) as w:
            if not w.has_source("a" * 64):
                with w.source("a" * 64, path="raw/game1.json"):
                    w.add_episode(episode())
    assert ldd_data.open(path).num_episodes == 1


def test_a_failure_after_a_commit_keeps_the_dataset(tmp_path):
    path = tmp_path / "ds"
    with pytest.raises(RuntimeError):
        with TrajectoryWriter(path, fields=FIELDS) as w:
            w.add_episode(episode())
            w.commit()
            raise RuntimeError("later")
    assert ldd_data.open(path).num_episodes == 1
    # an existing dataset never goes, committed or not; a folder that was there stays
    with pytest.raises(RuntimeError):
        with TrajectoryWriter(path):
            raise RuntimeError("nothing new")
    assert ldd_data.open(path).num_episodes == 1
    (tmp_path / "had").mkdir()
    with pytest.raises(RuntimeError):
        with TrajectoryWriter(tmp_path / "had", fields=FIELDS):
            raise RuntimeError("x")
    assert (tmp_path / "had").is_dir() and not list((tmp_path / "had").iterdir())


def test_a_clean_empty_close_keeps_an_empty_dataset_and_no_staging(tmp_path):
    with TrajectoryWriter(tmp_path / "empty", fields=FIELDS):
        pass
    assert ldd_data.open(tmp_path / "empty").num_episodes == 0
    with TrajectoryWriter(tmp_path / "ds", fields=FIELDS, shard_bytes=10) as w:
        for _ in range(3):
            w.add_episode(episode())
    assert sorted(p.name for p in (tmp_path / "ds").iterdir()) == ["manifest.json", "shards"]
    (tmp_path / "ds" / "_staging" / "000009").mkdir(parents=True)  # a dead writer's
    with TrajectoryWriter(tmp_path / "ds"):
        pass
    assert not (tmp_path / "ds" / "_staging").exists()
