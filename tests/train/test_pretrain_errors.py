"""`ldd-train pretrain` and `ldd-train evaluate` on bad input: one `Error:` line naming the path or the
option, exit 1 for bad input and OS errors, exit 2 for bad settings, never a traceback, and nothing
accepted silently (no run written for a setting that cannot work)."""
from __future__ import annotations

import os

import pytest
from click.testing import CliRunner

import synthetic
from ldd_data import TrajectoryWriter
from ldd_train.cli import main

QUICK = ["--no-progress", "--threads", "1", "--log-every", "1", "--eval-every", "0", "--model-args",
         "hidden=16", "--model-args", "channels=8", "--model-args", "text_hidden=8"]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return synthetic.make(tmp_path_factory.mktemp("syn") / "ds", 6, 8)


@pytest.fixture(scope="module")
def teacher(tiny, tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "run"
    r = CliRunner().invoke(main, ["pretrain", "--dataset", tiny, "--out", str(out), "--steps", "1",
                                  "--seq-len", "3", "--batch-size", "4", *QUICK])
    assert r.exit_code == 0, r.output
    return out


def error_line(args, code: int) -> str:
    """The one `Error:` line of a failed command (and that it failed as a command, not a crash)."""
    r = CliRunner().invoke(main, [str(a) for a in args])
    assert r.exit_code == code, r.output
    assert isinstance(r.exception, SystemExit), f"{type(r.exception).__name__}: {r.exception}\n{r.output}"
    lines = [ln for ln in r.output.splitlines() if ln.startswith("Error:")]
    assert len(lines) == 1 and "Traceback" not in r.output, r.output
    return lines[0]


def test_pretrain_on_an_empty_folder(tmp_path):
    (tmp_path / "empty").mkdir()
    line = error_line(["pretrain", "--dataset", tmp_path / "empty", "--out", tmp_path / "run", *QUICK], 1)
    assert str(tmp_path / "empty") in line and "manifest.json" in line


@pytest.mark.parametrize("option,value,says", [
    ("--seq-len", "0", "x>=1"), ("--steps", "0", "x>=1"), ("--steps", "-5", "x>=1"),
    ("--batch-size", "0", "x>=1"), ("--holdout", "-0.5", "0<=x<1"), ("--holdout", "1", "0<=x<1"),
    ("--seed", "-5", "x>=0"), ("--lr", "0", "x>0"), ("--log-every", "0", "x>=1"),
    ("--mode", "sideways", "random"),
])
def test_pretrain_option_ranges(tiny, tmp_path, option, value, says):
    line = error_line(["pretrain", "--dataset", tiny, "--out", tmp_path / "run", "--steps", "1", *QUICK,
                       option, value], 2)
    assert option in line and says in line
    assert not (tmp_path / "run").exists()


def test_python_configs_are_checked_too():
    from ldd_train.config import PretrainConfig
    for kw, says in ((dict(steps=0), "--steps 0: must be >= 1"), (dict(holdout=-0.5), "--holdout -0.5"),
                     (dict(loss_steps=5, seq_len=4), "--loss-steps 5")):
        with pytest.raises(ValueError, match=says):
            PretrainConfig(**kw)


def test_a_dataset_without_a_trainable_transition(tmp_path):
    with TrajectoryWriter(tmp_path / "one", fields=synthetic.FIELDS, name="one") as w:
        w.add_episode(synthetic.episode("up", (0, 0), 1, (1, 1)))
        w.add_episode(synthetic.episode("up", (2, 0), 1, (1, 1)))
    line = error_line(["pretrain", "--dataset", tmp_path / "one", "--out", tmp_path / "run", "--steps", "2",
                       *QUICK], 1)
    assert str(tmp_path / "one") in line and "no trainable transition" in line
    assert not (tmp_path / "run" / "teacher.pt").exists()


def test_resume_of_a_run_that_does_not_exist(tiny, tmp_path):
    line = error_line(["pretrain", "--dataset", tiny, "--out", tmp_path / "nope", "--resume", *QUICK], 1)
    assert str(tmp_path / "nope") in line and "--resume" in line
    assert not (tmp_path / "nope").exists()
    (tmp_path / "empty").mkdir()
    line = error_line(["pretrain", "--dataset", tiny, "--out", tmp_path / "empty", "--resume", *QUICK], 1)
    assert "no run there" in line


def test_settings_the_model_cannot_take(tiny, tmp_path):
    line = error_line(["pretrain", "--dataset", tiny, "--out", tmp_path / "run", "--steps", "1", *QUICK,
                       "--model-args", "nosuch=1"], 2)
    assert "--model-args" in line and "nosuch" in line
    line = error_line(["pretrain", "--dataset", tiny, "--out", tmp_path / "run", "--eval-split", "dev",
                       *QUICK], 2)
    assert "--eval-split dev" in line and "no such split" in line


def test_out_under_a_file(tiny, tmp_path):
    (tmp_path / "file").write_text("x")
    line = error_line(["pretrain", "--dataset", tiny, "--out", tmp_path / "file" / "run", "--steps", "1",
                       "--seq-len", "3", *QUICK], 1)
    assert str(tmp_path / "file") in line


def test_evaluate_a_garbage_file_or_a_folder(tiny, teacher, tmp_path):
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(os.urandom(512))
    line = error_line(["evaluate", "--model", garbage, "--dataset", tiny], 1)
    assert str(garbage) in line and "refused" in line
    (tmp_path / "folder").mkdir()
    line = error_line(["evaluate", "--model", tmp_path / "folder", "--dataset", tiny], 1)
    assert str(tmp_path / "folder") in line and "not a pretraining checkpoint" in line
    # a run directory: the message points at its teacher
    line = error_line(["evaluate", "--model", teacher, "--dataset", tiny], 1)
    assert str(teacher / "teacher.pt") in line
    line = error_line(["evaluate", "--model", tmp_path / "missing.pt", "--dataset", tiny], 1)
    assert str(tmp_path / "missing.pt") in line
    line = error_line(["evaluate", "--model", teacher / "teacher.pt", "--dataset", tmp_path / "folder"], 1)
    assert str(tmp_path / "folder") in line
    line = error_line(["evaluate", "--model", teacher / "teacher.pt", "--dataset", tiny, "--split", "dev"], 2)
    assert "--split dev" in line and "no such split" in line
    line = error_line(["evaluate", "--model", teacher / "teacher.pt", "--dataset", tiny, "--seq-len", "0"], 2)
    assert "--seq-len" in line


def test_every_command_reports_errors_the_same_way():
    from ldd_train.cli import Command
    assert main.commands and all(isinstance(c, Command) for c in main.commands.values())
