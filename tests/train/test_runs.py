"""Run directories: checkpoints and teacher files are plain data, loaded with ``weights_only=True``
(a crafted file is refused with one line naming it, and its payload never runs); RNG states survive
a save and load exactly; ``Metrics`` writes the columns a loop names, to the file it names."""
from __future__ import annotations

import os
import pickle
import random
import shutil

import numpy as np
import pytest
import synthetic
import torch
from click.testing import CliRunner

from ldd_train.cli import main
from ldd_train.config import PretrainConfig
from ldd_train.loops.pretrain import pretrain
from ldd_train.models import load_model, load_teacher
from ldd_train.runs import (
    Metrics,
    RunDir,
    UnsafeFileError,
    load_plain,
    read_metrics,
    rng_state,
    set_rng_state,
)


class Payload:
    """Unpickling this creates ``marker``: what a crafted checkpoint would do with real code."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return exec, (f"open({self.marker!r}, 'w').close()",)


def evil_zip(path, marker) -> None:  # torch's own zip format, the payload inside data.pkl
    torch.save({"version": 2, "spec": {}, "model": {}, "step": 2, "x": Payload(marker)}, path)


def evil_raw(path, marker) -> None:  # a bare pickle, the legacy format torch.load also reads
    with open(path, "wb") as f:
        pickle.dump({"spec": {}, "x": Payload(marker)}, f)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A finished 4-step run (checkpoints 2 and 4, a teacher) on the synthetic grid world."""
    root = tmp_path_factory.mktemp("runs")
    ds = synthetic.make(root / "ds", 8, 12)
    torch.set_num_threads(1)
    pretrain(PretrainConfig(dataset=ds, out=str(root / "run"), steps=4, batch_size=8, seq_len=4, log_every=2,
                            eval_every=0, eval_batches=2, holdout=0.25, checkpoint_every=2, progress=False,
                            threads=1, model_args={"hidden": 16, "channels": 8, "text_hidden": 8},
                            head_args={"hidden": 16, "coarse": 4}))
    return ds, root / "run"


def copy_run(run, tmp_path):
    dst = tmp_path / "run"
    shutil.copytree(run, dst, symlinks=True)
    return dst


def one_line_error(output: str) -> str:
    lines = [line for line in output.strip().splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in output, output
    return lines[0]


def test_checkpoints_and_teachers_are_plain_data(run):
    _, path = run
    for f in (path / "checkpoints" / "4" / "state.pt", path / "teacher.pt"):
        blob = torch.load(f, weights_only=True)  # raises on anything but plain data
        assert "spec" in blob
    ck = RunDir(path).load()
    assert ck["version"] == 3 and ck["step"] == 4 and set(ck["vocabs"]) == {"note", "task"}


@pytest.mark.parametrize("make", [evil_zip, evil_raw])
def test_resume_refuses_a_crafted_checkpoint(run, tmp_path, make):
    _, src = run
    dst = copy_run(src, tmp_path)
    state = dst / "checkpoints" / "4" / "state.pt"
    marker = tmp_path / "code-ran"
    make(state, marker)
    r = CliRunner().invoke(main, ["pretrain", "--out", str(dst), "--steps", "6", "--resume", "--no-progress"])
    assert r.exit_code == 1  # bad input: one Error: line, exit 1 (2 is for usage)
    line = one_line_error(r.output)
    assert str(state) in line and "refused" in line, line
    assert not marker.exists(), "the checkpoint's payload ran"
    with pytest.raises(UnsafeFileError, match="refused"):
        RunDir(dst).load()
    assert not marker.exists()


@pytest.mark.parametrize("target", ["checkpoint", "teacher"])
def test_evaluate_refuses_a_crafted_model(run, tmp_path, target):
    ds, src = run
    dst = copy_run(src, tmp_path)
    marker = tmp_path / "code-ran"
    if target == "checkpoint":
        evil_zip(dst / "checkpoints" / "4" / "state.pt", marker)
        model, named = dst / "checkpoints" / "4", dst / "checkpoints" / "4" / "state.pt"
    else:
        evil_raw(dst / "teacher.pt", marker)
        model = named = dst / "teacher.pt"
    r = CliRunner().invoke(main, ["evaluate", "--model", str(model), "--dataset", ds, "--batches", "1"])
    assert r.exit_code == 1  # bad input: one Error: line, exit 1 (2 is for usage)
    line = one_line_error(r.output)
    assert str(named) in line and "refused" in line and "builtins.exec" in line, line
    assert not marker.exists(), "the model file's payload ran"
    with pytest.raises(UnsafeFileError):
        load_model(model)
    assert not marker.exists()


def test_evaluate_a_checkpoint_directory_equals_its_teacher(run):
    """The last checkpoint holds the teacher's weights and vocabularies: same scores."""
    ds, path = run
    args = ["--dataset", ds, "--batches", "2", "--batch-size", "4"]
    a = CliRunner().invoke(main, ["evaluate", "--model", str(path / "teacher.pt"), *args])
    b = CliRunner().invoke(main, ["evaluate", "--model", str(path / "checkpoints" / "4"), *args])
    assert a.exit_code == 0 and b.exit_code == 0, (a.output, b.output)
    assert a.output == b.output
    _, extra = load_teacher(path / "checkpoints" / "last")
    assert extra["steps"] == 4 and extra["config"]["steps"] == 4 and set(extra["vocabs"]) == {"note", "task"}


def test_damaged_or_missing_model_files_are_one_line_errors(run, tmp_path):
    ds, _ = run
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a torch file at all")
    for bad, want in ((garbage, "refused"), (tmp_path / "absent.pt", "no such model file"),
                      (tmp_path, "a directory, not a pretraining checkpoint")):
        r = CliRunner().invoke(main, ["evaluate", "--model", str(bad), "--dataset", ds])
        assert r.exit_code == 1  # bad input: one Error: line, exit 1 (2 is for usage)
        line = one_line_error(r.output)
        assert str(bad) in line and want in line, line
    plain = tmp_path / "plain.pt"
    torch.save({"weights": torch.zeros(2)}, plain)
    with pytest.raises(UnsafeFileError, match="not an ldd teacher file"):
        load_model(plain)
    whole = tmp_path / "module.pt"  # a pickled module (what torch.save(model) writes) is code too
    torch.save(torch.nn.Linear(2, 2), whole)
    with pytest.raises(UnsafeFileError, match=r"pickled objects \(torch\.nn\.modules\.linear\.Linear\)"):
        load_model(whole)


def test_rng_state_round_trips_through_a_plain_file(tmp_path):
    random.seed(3), np.random.seed(4), torch.manual_seed(5)
    np.random.standard_normal()  # leaves a cached Gaussian in numpy's state
    torch.save(rng_state(), tmp_path / "rng.pt")
    want = (random.random(), np.random.standard_normal(3).tolist(), torch.rand(3).tolist())
    random.seed(0), np.random.seed(0), torch.manual_seed(0)
    set_rng_state(load_plain(tmp_path / "rng.pt"))
    assert (random.random(), np.random.standard_normal(3).tolist(), torch.rand(3).tolist()) == want


def test_metrics_columns_file_and_resume(tmp_path):
    rd = RunDir(tmp_path / "r")
    m = Metrics(rd, ["return", "length"], file="eval.csv", tensorboard=False)
    for step in (10, 20, 30):
        m.log(step, "eval", {"return": step / 10, "length": 5, "not_a_column": 1.0})
    m.log(40, "eval", {"return": 4.0})
    m.close()
    lines = (rd.path / "eval.csv").read_text().splitlines()
    assert lines[:2] == ["step,split,return,length", "10,eval,1.0,5"]
    assert not (rd.path / "metrics.csv").exists()
    assert read_metrics(rd.path, file="eval.csv")[-1] == {"step": 40.0, "split": "eval", "return": 4.0,
                                                           "length": None}
    # resuming from step 20 keeps the rows up to it
    Metrics(rd, ["return", "length"], file="eval.csv", resume_step=20, tensorboard=False).close()
    assert [r["step"] for r in read_metrics(rd.path / "eval.csv")] == [10, 20]
    with pytest.raises(ValueError, match="columns"):
        Metrics(rd, ["return"], file="eval.csv", resume_step=20, tensorboard=False)
    assert os.path.getsize(rd.path / "eval.csv") > 0
