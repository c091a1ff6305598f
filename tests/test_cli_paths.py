"""Paths and names: a local path is never taken for a Hub repo id, every command that opens a dataset
fails in one `Error:` line that says what it tried, registry names look under one data root that the
messages print, the demo's datasets answer to the registry names, `pretrain --make` builds a registry
dataset with its recipe, and a recipe runs from any directory."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

import ldd_data
from ldd_data import backends
from ldd_envs.commands import main as data_main
from ldd_train import registry
from ldd_train.cli import main as train_main

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


@pytest.fixture
def here(tmp_path, monkeypatch):
    """A working directory with a data/ folder (as the repository has), and no Hub: a test that
    reaches resolve_repo fails."""
    (tmp_path / "data").mkdir()
    monkeypatch.chdir(tmp_path)

    def no_hub(repo_id, revision=None):
        raise AssertionError(f"tried the Hub for {repo_id!r}")

    monkeypatch.setattr(backends, "resolve_repo", no_hub)
    return tmp_path


def test_the_path_rule(here):
    (here / "mine").mkdir()
    local = {"data/rtfm-held-out": "data/ exists here", "./x/y": "it starts with '.'",
             "/nowhere/x": "it starts with '/'", "~nobody/x": "it starts with '~'",
             "mine/ds": "mine/ exists here", "nope": "it is not of the form owner/name",
             "a/b/c": "it is not of the form owner/name", "mine": "it exists here"}
    for name, why in local.items():
        assert backends.local_reason(name) == why, name
        assert not backends.is_hub_id(name)
    for name in ("owner/name", "ldd-test/tiny", "Org.x/data_set-1"):
        assert backends.is_hub_id(name), name


def one_error(r, code: int, *parts: str):
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert r.exit_code == code, r.output
    assert len(lines) == 1 and lines[0].startswith("Error: "), r.output
    for p in parts:
        assert p in lines[0], (p, lines[0])
    assert "Traceback" not in r.output


def test_every_command_that_opens_a_dataset_says_it_tried_a_path(here):
    """The issue's `data/rtfm-held-out`: ~30 lines of Hub traceback before; now one line, no network."""
    said = ("data/rtfm-held-out: no such dataset directory (tried as a local path because data/ exists here",)
    for args in (["info"], ["stats"], ["validate"], ["show", "--episode", "0"], ["export-hf"]):
        argv = [args[0], "data/rtfm-held-out", *args[1:]] + (["out-hf"] if args[0] == "export-hf" else [])
        one_error(CliRunner().invoke(data_main, argv), 1, *said)
    one_error(CliRunner().invoke(train_main, ["pretrain", "--dataset", "data/rtfm-held-out", "--steps", "1"]),
              1, *said)
    teacher = here / "teacher.pt"
    teacher.write_bytes(b"")
    r = CliRunner().invoke(train_main, ["evaluate", "--model", str(teacher),
                                        "--dataset", "data/rtfm-held-out"])
    assert r.exit_code == 1 and "Traceback" not in r.output  # the model is refused first or the dataset
    with pytest.raises(ldd_data.DatasetError, match="tried as a local path because it starts with '.'"):
        ldd_data.open("./data/absent")


def test_a_hub_id_that_cannot_be_fetched_is_one_line(tmp_path):
    """An owner/name that is not local is tried on the Hub; offline with an empty cache, the error is one
    line saying so (the Hub's own message runs to a paragraph)."""
    env = {**os.environ, "HF_HUB_CACHE": str(tmp_path / "cache"), "HF_HUB_OFFLINE": "1"}
    r = subprocess.run([str(BIN / "ldd-data"), "info", "someone/absent"], capture_output=True, text=True,
                       env=env, cwd=tmp_path)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 1 and len(lines) == 1, r.stderr
    assert lines[0].startswith("Error: someone/absent: not a local dataset, so tried as a Hub dataset repo "
                               "id: it is not in the local Hugging Face cache (HF_HUB_OFFLINE is set)"), lines


def tiny_dataset(path: Path, episodes: int = 3) -> Path:
    from ldd_envs.rollouts import ingest_rollouts
    ingest_rollouts("two-exits-v0", path, episodes, policy="random", max_steps=6, progress=False)
    return path


@pytest.fixture
def reg(tmp_path, monkeypatch):
    """A registry file of our own and a data root under tmp_path."""
    f = tmp_path / "datasets.toml"
    monkeypatch.setenv("LDD_DATASETS", str(f))
    monkeypatch.setenv("LDD_DATA_ROOT", str(tmp_path / "root"))
    return f


def test_registry_root_and_message(reg, tmp_path, monkeypatch):
    reg.write_text('[toy]\npath = "toy"\nmake = "bash pipelines/toy.sh"\nrecipe = "bash pipelines/toy.sh"\n')
    with pytest.raises(FileNotFoundError) as e:
        registry.resolve("toy")
    msg = str(e.value)
    root = tmp_path / "root"
    assert f"looked for {root / 'toy'} under the data root {root} ($LDD_DATA_ROOT)" in msg
    assert f"`bash {REPO}/pipelines/toy.sh`" in msg and "--dataset toy --make" in msg and "\n" not in msg
    monkeypatch.delenv("LDD_DATA_ROOT")
    assert registry.data_root() == REPO / "data"  # where the README's commands write
    with pytest.raises(FileNotFoundError, match="set LDD_DATA_ROOT to look elsewhere"):
        registry.resolve("toy")
    with pytest.raises(FileNotFoundError, match="neither a path nor a registered dataset .*registered: toy"):
        registry.resolve("nope")
    # the shipped registry: every command of it names a script that exists
    monkeypatch.delenv("LDD_DATASETS")
    for e in registry.entries().values():
        for cmd in filter(None, (e.make, e.recipe)):
            script = next(w for w in cmd.split() if w.startswith("pipelines/"))
            assert (REPO / script).is_file(), (e.name, cmd)


def test_demo_copy_answers_to_the_name_without_hiding_a_local_one(reg, tmp_path):
    demo = tiny_dataset(tmp_path / "demo-out" / "toy", 2)
    reg.write_text(f'[toy]\npath = "toy"\ndemo = "{demo}"\n')  # an absolute demo path stays itself
    assert registry.resolve("toy") == str(demo)
    local = tiny_dataset(tmp_path / "root" / "toy", 4)
    assert registry.resolve("toy") == str(local)


def test_pretrain_make_builds_the_dataset_then_trains(reg, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the make command runs in the repository whatever the cwd
    reg.write_text('[toy]\npath = "toy"\nmake = "test -f pyproject.toml && ldd-data ingest rollouts '
                   '--env two-exits-v0 --policy random --episodes 4 --max-steps 6 --out $LDD_DATA_ROOT/toy"\n'
                   '[broken]\npath = "broken"\nmake = "exit 3"\n[none]\npath = "none"\n')
    base = ["pretrain", "--steps", "1", "--batch-size", "2", "--seq-len", "2", "--no-progress",
            "--threads", "1", "--eval-batches", "1", "--model-args", "hidden=8"]
    r = CliRunner().invoke(train_main, [*base, "--dataset", "toy", "--make", "--out", str(tmp_path / "run")])
    assert r.exit_code == 0, r.output
    assert ldd_data.open(tmp_path / "root" / "toy").num_episodes == 4
    assert (tmp_path / "run" / "teacher.pt").is_file()
    one_error(CliRunner().invoke(train_main, [*base, "--dataset", "broken", "--make"]), 1,
              "`exit 3`", "exited with status 3")
    r = CliRunner().invoke(train_main, [*base, "--dataset", "none", "--make"])
    assert r.exit_code == 2 and "has no make command" in r.output
    r = CliRunner().invoke(train_main, [*base, "--dataset", str(tmp_path / "root" / "toy"), "--make"])
    assert r.exit_code == 2 and "is not one" in r.output


def test_a_recipe_runs_from_any_directory(tmp_path):
    """STAGE=data stops the RTFM recipe after its datasets, written under LDD_DATA_ROOT (not the cwd)."""
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}", "STAGE": "data", "EPISODES": "3",
           "LDD_DATA_ROOT": str(tmp_path / "root")}
    r = subprocess.run(["bash", str(REPO / "pipelines" / "rtfm.sh")], cwd=elsewhere, env=env,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "STAGE=data: no training" in r.stdout
    for name in ("rtfm-expert", "rtfm-random"):
        assert ldd_data.open(tmp_path / "root" / name).num_episodes == 3
    assert not list(elsewhere.iterdir())
