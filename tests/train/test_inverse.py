"""``ldd-train idm`` and ``ldd-data label`` with it: on a toy game whose action is identifiable from two
frames the inverse model reaches >= 0.99 held-out accuracy (far above the majority action); a run
resumes exactly; labelling an action-free copy through the CLI gives those actions, and a labelling run
SIGKILLed after its second commit leaves the dataset valid and resumes to the same labels."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import moves
import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from click.testing import CliRunner

import ldd_data
from ldd_data.validate import validate
from ldd_envs.commands import main as data_main
from ldd_train.cli import main as train_main
from ldd_train.loops.configs import IdmConfig
from ldd_train.loops.idm import train_idm

ROOT = Path(__file__).resolve().parents[2]
SMALL = {"emb": 16, "channels": 16, "layers": 1, "hidden": 32}
HEAD = {"hidden": 32, "channels": 16}


def config(data, out, **kw) -> IdmConfig:
    base = dict(dataset=str(data), out=str(out), steps=80, batch_size=16, lr=3e-3, drop=["task"],
                model_args=dict(SMALL), head_args=dict(HEAD), progress=False, checkpoint_every=40)
    base.update(kw)
    return IdmConfig(**base)


@pytest.fixture(scope="module")
def idm_run(tmp_path_factory):
    torch.set_num_threads(1)
    d = tmp_path_factory.mktemp("idm")
    data, _ = moves.make(d / "logged", 120, splits=("train", "train", "train", "dev"))
    result = train_idm(config(data, d / "run"))
    return d / "run", result


def test_idm_reaches_held_out_accuracy_with_run_dir_conventions(idm_run):
    run, result = idm_run
    ev = json.loads((run / "eval.json").read_text())
    assert ev["split"] == {"split": "dev", "episodes": 30} and ev["count"] == 30 * 11
    assert ev["accuracy"] >= 0.99, ev
    assert ev["majority_accuracy"] < 0.4                       # five actions: the majority gets ~1/4
    assert set(ev["per_class"]) == {"0", "1", "2", "3", "4"}
    assert all(c["recall"] >= 0.9 for c in ev["per_class"].values())
    for name in ("config.json", "episodes.json", "metrics.csv", "idm.pt", "labeller.json", "result.json"):
        assert (run / name).is_file(), name
    assert (run / "checkpoints" / "last" / "state.pt").is_file() and any((run / "tb").iterdir())
    assert result["eval"]["accuracy"] == ev["accuracy"]


def test_idm_resume_is_exact(tmp_path):
    data, _ = moves.make(tmp_path / "logged", 16)
    whole = config(data, tmp_path / "whole", steps=4, checkpoint_every=2)
    train_idm(whole)
    train_idm(config(data, tmp_path / "part", steps=2, checkpoint_every=2))
    train_idm(config(data, tmp_path / "part", steps=4, checkpoint_every=2), resume=True, changed={"steps"})
    a = torch.load(tmp_path / "whole" / "idm.pt", weights_only=True)["state_dict"]
    b = torch.load(tmp_path / "part" / "idm.pt", weights_only=True)["state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    res = CliRunner().invoke(train_main, ["idm", "--dataset", data, "--out", str(tmp_path / "whole")])
    assert res.exit_code == 2 and "already holds a run" in res.output


def printed(output: str) -> dict:
    """The command's JSON line (the progress bar shares the output)."""
    return json.loads(next(line[line.index("{"):] for line in output.splitlines() if '{"dataset"' in line))


KILLER = """
import os, signal, sys
import ldd_data.label as L
from ldd_train.loops.idm import IdmLabeller
real, calls = L.atomic_write_json, [0]
def commit(path, obj, compact=False):
    calls[0] += 1
    if calls[0] == 3:            # the third shard's file is in place, its manifest commit never happens
        os.kill(os.getpid(), signal.SIGKILL)
    real(path, obj, compact)
L.atomic_write_json = commit
L.label_dataset(sys.argv[1], "idm", IdmLabeller(sys.argv[2]))
"""


def test_label_cli_kill_and_resume(idm_run, tmp_path):
    run, _ = idm_run
    data, truth = moves.make(tmp_path / "free", 40, length=10, seed=9, logged=False, shard_bytes=3000)
    copy = shutil.copytree(data, tmp_path / "copy")
    res = CliRunner().invoke(data_main, ["label", str(copy), "--model", str(run), "--name", "idm"])
    assert res.exit_code == 0, res.output
    shards = len(ldd_data.open(data).manifest["shards"])
    assert printed(res.output)["shards"] == shards > 3
    proc = subprocess.run([sys.executable, "-c", KILLER, data, str(run)], cwd=ROOT, capture_output=True,
                          text=True)
    assert proc.returncode == -9, proc.stderr
    rep = validate(data)
    assert rep.ok, rep.problems                               # the dataset and two committed shards
    assert any("covers 2 of" in w for w in rep.warnings)
    assert any("not in labels.json" in w for w in rep.warnings)                # the killed run's file
    res = CliRunner().invoke(data_main, ["label", data, "--model", str(run), "--name", "idm"])
    assert res.exit_code == 0, res.output
    assert printed(res.output)["committed_now"] == shards - 2
    assert validate(data).ok and not validate(data).warnings
    for f in sorted((Path(copy) / "labels" / "idm").glob("*.parquet")):   # the same labels as one run
        assert pq.read_table(f).equals(pq.read_table(Path(data) / "labels" / "idm" / f.name)), f.name
    got = ldd_data.open(data, labels="idm")
    acc = np.mean([a == b for i, e in enumerate(got.episode_ids())
                   for a, b in zip(got.episode(e, ["action"])["action"][:-1], truth[i])])
    assert acc >= 0.99
    res = CliRunner().invoke(data_main, ["label", data, "--model", str(tmp_path), "--name", "x"])
    assert res.exit_code == 1 and "not a labelling model" in res.output
