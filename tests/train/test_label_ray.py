"""``ldd-data label --engine ray``: the shards are labelled by Ray tasks (ldd_data.parallel.ray_map, the
Ray path of every bulk job) on a local Ray of 2 CPUs, and the label set equals the local engine's (the
same Parquet files, the same manifest statistics); a task that fails leaves the other shards committed
and a rerun finishes the set."""
from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import moves
import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

import ldd_data
from ldd_data.format.files import DatasetError
from ldd_data.label import label_dataset
from ldd_data.parallel import ParallelError
from ldd_data.validate import validate
from ldd_envs.commands import main as data_main
from ldd_train.loops.configs import IdmConfig
from ldd_train.loops.idm import train_idm

ray = pytest.importorskip("ray", reason="ray is an optional extra (pip install 'ldd[ray]')")


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    """One local Ray of 2 CPUs for the module (ray_map joins a running Ray and leaves it running)."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])   # the test's labeller, by value
    yield
    ray.shutdown()


def printed(output: str) -> dict:
    return json.loads(next(line[line.index("{"):] for line in output.splitlines() if '{"dataset"' in line))


def test_label_on_ray_equals_local(tmp_path):
    logged, _ = moves.make(tmp_path / "logged", 24, splits=("train", "train", "train", "dev"))
    run = tmp_path / "idm"
    train_idm(IdmConfig(dataset=str(logged), out=str(run), steps=3, batch_size=8, drop=["task"],
                        model_args={"emb": 8, "channels": 8, "layers": 1, "hidden": 16},
                        head_args={"hidden": 16, "channels": 8}, progress=False, checkpoint_every=3))
    free, _ = moves.make(tmp_path / "free", 30, length=10, seed=9, logged=False, shard_bytes=3000)
    on_ray = Path(shutil.copytree(free, tmp_path / "on_ray"))
    res = CliRunner().invoke(data_main, ["label", str(free), "--model", str(run), "--name", "idm"])
    assert res.exit_code == 0, res.output
    res = CliRunner().invoke(data_main, ["label", str(on_ray), "--model", str(run), "--name", "idm",
                                         "--engine", "ray", "--workers", "2"])
    assert res.exit_code == 0, res.output
    shards = len(ldd_data.open(free).manifest["shards"])
    assert printed(res.output)["shards"] == printed(res.output)["committed_now"] == shards > 3
    here, there = Path(free) / "labels" / "idm", on_ray / "labels" / "idm"
    files = sorted(p.name for p in here.glob("*.parquet"))
    assert files == sorted(p.name for p in there.glob("*.parquet")) and len(files) == shards
    for f in files:
        assert pq.read_table(there / f).equals(pq.read_table(here / f)), f
    a, b = (json.loads((Path(p) / "labels" / "idm" / "labels.json").read_text()) for p in (free, on_ray))
    assert a["shards"] == b["shards"] and a["stats"] == b["stats"] and a["model"] == b["model"]
    assert validate(on_ray).ok and not validate(on_ray).warnings
    got, want = ldd_data.open(on_ray, labels="idm"), ldd_data.open(free, labels="idm")
    e = got.episode_ids()[5]
    np.testing.assert_array_equal(got.episode(e, ["action"])["action"], want.episode(e, ["action"])["action"])


class BreaksOnShard:
    """Labels every step 0, except that one shard's task raises (as a model that fails there)."""

    n_actions = 5
    identity = {"kind": "test", "sha256": "0" * 64}

    def __init__(self, bad_start: int | None):
        self.bad_start = bad_start

    def label(self, ds, start, stop):
        if start == self.bad_start:
            raise RuntimeError(f"the model broke on the shard at step {start}")
        return np.zeros(stop - start, np.int64), np.ones(stop - start, np.float32)


def test_a_failed_task_keeps_the_other_shards(tmp_path):
    free, _ = moves.make(tmp_path / "free", 30, length=10, seed=9, logged=False, shard_bytes=3000)
    shards = ldd_data.open(free).manifest["shards"]
    broke = "a Ray task failed: RuntimeError: the model broke on the shard"
    with pytest.raises(ParallelError, match=broke) as e:
        label_dataset(free, "zero", BreaksOnShard(int(shards[1]["start"])), engine="ray")
    assert "\n" not in str(e.value)   # one line, without Ray's remote traceback
    m = json.loads((Path(free) / "labels" / "zero" / "labels.json").read_text())
    assert len(m["shards"]) == len(shards) - 1 and shards[1]["id"] not in {s["id"] for s in m["shards"]}
    assert [s["start"] for s in m["shards"]] == sorted(s["start"] for s in m["shards"])
    done = label_dataset(free, "zero", BreaksOnShard(None), engine="ray")
    assert done["committed_now"] == 1 and done["shards"] == len(shards)
    assert validate(free).ok and not validate(free).warnings
    with pytest.raises(ValueError, match="engine 'spark': use local or ray"):
        label_dataset(free, "zero", BreaksOnShard(None), engine="spark")
    assert issubclass(ParallelError, DatasetError)   # the CLI prints it as one Error: line
