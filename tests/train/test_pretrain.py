"""`ldd-train pretrain` end to end on datasets the tests make: overfitting, held-out accuracy against
the copy baseline, kill + resume equality, DDP against one process, ablation flags, the registry."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

import synthetic
from ldd_train.cli import main
from ldd_train.config import PretrainConfig
from ldd_train.loops.pretrain import pretrain
from ldd_train.models import load_model
from ldd_train.runs import read_metrics

ROOT = Path(__file__).resolve().parents[2]
EXACT = ["loss", "cell_acc", "changed_acc", "copy_acc", "cells", "changed"]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return synthetic.make(tmp_path_factory.mktemp("syn") / "ds", 8, 12)


def small(**kw) -> PretrainConfig:
    # a fixed rate: these tests check what the loop learns and writes; the schedule has its own tests
    # (test_pretrain_selection.py)
    base = dict(batch_size=8, seq_len=4, lr=3e-3, log_every=10, eval_every=0, holdout=0.0, progress=False,
                schedule="constant", warmup=0, threads=1,
                model_args={"hidden": 32, "channels": 16, "text_hidden": 16},
                head_args={"hidden": 32, "coarse": 4})
    base.update(kw)
    return PretrainConfig(**base)


def test_overfits_a_tiny_dataset(tiny, tmp_path):
    res = pretrain(small(dataset=tiny, out=str(tmp_path / "run"), steps=120))
    rows = [r for r in read_metrics(tmp_path / "run") if r["split"] == "train"]
    last = rows[-1]
    assert last["step"] == 120
    assert last["cell_acc"] >= 0.99, last
    # it learned the moves, not just to copy (copying gets 34/36 of the cells)
    assert last["copy_acc"] == pytest.approx(34 / 36, abs=0.01)
    assert last["changed_acc"] >= 0.95, last
    assert rows[0]["loss"] > 3 * last["loss"]
    run = tmp_path / "run"
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["config"]["steps"] == 120 and cfg["model"]["encoder"] == "grid_text"
    assert cfg["dataset"]["fields"] == ["grid", "note"] and cfg["dataset"]["episode_text"] == ["task"]
    assert os.readlink(run / "checkpoints" / "last") == "120"
    assert list((run / "tb").iterdir()), "no TensorBoard events"
    teacher = load_model(run / "teacher.pt")
    assert teacher.target == "grid" and res["steps"] == 120


def test_language_matters_and_drop_removes_it(tmp_path):
    """The moves depend on the task text. With one-transition windows (no motion history to read
    the direction from) and enough episodes that positions say nothing about the direction, the
    model learns the moves with the task and cannot without it."""
    varied = synthetic.make(tmp_path / "ds", 240, 12, seed=1)
    runs = {}
    for name, drop in (("with", []), ("without", ["task", "note"])):
        pretrain(small(dataset=varied, out=str(tmp_path / name), steps=150, seq_len=1, batch_size=16,
                       drop=drop))
        runs[name] = [r for r in read_metrics(tmp_path / name) if r["split"] == "train"][-1]
    cfg = json.loads((tmp_path / "without" / "config.json").read_text())
    assert cfg["dataset"]["fields"] == ["grid"] and cfg["dataset"]["episode_text"] == []
    assert set(cfg["model"]["fields"]) == {"grid"}
    assert runs["with"]["changed_acc"] >= 0.85, runs
    # without the direction, the new position is a guess among 4 (the vacated cell is still easy)
    assert runs["without"]["changed_acc"] < 0.65, runs


def _proc(args, **kw):
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    return subprocess.Popen([sys.executable, "-m", "ldd_train.cli", "pretrain", *args], env=env, cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _args(ds, out, steps):
    return ["--dataset", ds, "--out", str(out), "--steps", str(steps), "--batch-size", "8", "--seq-len", "4",
            "--lr", "3e-3", "--log-every", "5", "--checkpoint-every", "5", "--keep-checkpoints", "2",
            "--eval-every", "20", "--eval-batches", "2", "--holdout", "0.25", "--threads", "1",
            "--no-progress",
            "--model-args", "hidden=32", "--model-args", "channels=16", "--head-args", "hidden=32"]


def test_kill_and_resume_equals_uninterrupted(tiny, tmp_path):
    steps = 60
    whole = _proc(_args(tiny, tmp_path / "whole", steps))
    assert whole.wait(300) == 0, whole.stderr.read()
    killed = _proc(_args(tiny, tmp_path / "cut", steps))
    link = tmp_path / "cut" / "checkpoints" / "last"
    deadline = time.time() + 120
    while time.time() < deadline and killed.poll() is None:
        if link.is_symlink() and int(os.readlink(link)) >= 15:
            break
        time.sleep(0.005)
    killed.send_signal(signal.SIGKILL)
    killed.wait()
    cut_at = int(os.readlink(link))
    assert cut_at < steps and not (tmp_path / "cut" / "result.json").exists(), "the run was not interrupted"
    resumed = _proc(_args(tiny, tmp_path / "cut", steps) + ["--resume"])
    assert resumed.wait(300) == 0, resumed.stderr.read()
    a, b = read_metrics(tmp_path / "whole"), read_metrics(tmp_path / "cut")
    assert [(r["step"], r["split"]) for r in a] == [(r["step"], r["split"]) for r in b]
    for ra, rb in zip(a, b):
        for k in EXACT:
            assert ra[k] == pytest.approx(rb[k], rel=1e-6, abs=1e-9), (ra["step"], ra["split"], k)
    ta, tb = load_model(tmp_path / "whole" / "teacher.pt"), load_model(tmp_path / "cut" / "teacher.pt")
    for (k, x), (_, y) in zip(ta.state_dict().items(), tb.state_dict().items()):
        assert torch.allclose(x, y, atol=1e-6), k
    kept = sorted(int(p.name) for p in (tmp_path / "cut" / "checkpoints").iterdir() if p.name.isdigit())
    assert kept == [steps - 5, steps]


def test_ddp_two_processes_match_one(tmp_path):
    """Episodes of exactly seq_len + 1 steps in lanes mode: one process with 8 lanes sees all 8
    episodes per batch; two DDP processes with 4 lanes each see 4 each, the union being the same
    batch, so averaged gradients, losses and weights must match the single process."""
    ds = synthetic.make(tmp_path / "ds", 8, 5)
    args = ["--dataset", ds, "--steps", "12", "--batch-size", "8", "--seq-len", "4", "--mode", "lanes",
            "--lr", "3e-3", "--log-every", "3", "--eval-every", "0", "--holdout", "0", "--threads", "1",
            "--no-progress", "--model-args", "hidden=32", "--model-args", "channels=16",
            "--head-args", "hidden=32"]
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    one = subprocess.run([sys.executable, "-m", "ldd_train.cli", "pretrain", *args,
                          "--out", str(tmp_path / "one")],
                         env=env, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert one.returncode == 0, one.stderr
    two = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2",
                          "--master_port", str(29400 + os.getpid() % 500), "-m", "ldd_train.cli", "pretrain",
                          *args, "--out", str(tmp_path / "two")],
                         env=env, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert two.returncode == 0, two.stderr
    assert json.loads((tmp_path / "two" / "config.json").read_text())["world_size"] == 2
    a, b = read_metrics(tmp_path / "one"), read_metrics(tmp_path / "two")
    assert [r["step"] for r in a] == [r["step"] for r in b] == [3, 6, 9, 12]
    for ra, rb in zip(a, b):
        assert ra["cells"] == rb["cells"]
        assert ra["loss"] == pytest.approx(rb["loss"], rel=1e-3)
    assert a[-1]["loss"] < a[0]["loss"]
    ta, tb = load_model(tmp_path / "one" / "teacher.pt"), load_model(tmp_path / "two" / "teacher.pt")
    for (k, x), (_, y) in zip(ta.state_dict().items(), tb.state_dict().items()):
        assert torch.allclose(x, y, atol=1e-4), k


def test_cli_errors_and_registry(tiny, tmp_path, monkeypatch):
    r = CliRunner().invoke(main, ["pretrain", "--dataset", str(tmp_path / "nope")])
    assert r.exit_code == 1 and "nope: no such dataset directory (tried as a local path" in r.output
    r = CliRunner().invoke(main, ["pretrain", "--dataset", tiny, "--drop", "hp",
                                  "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "cannot drop ['hp']" in r.output
    r = CliRunner().invoke(main, ["pretrain", "--dataset", tiny, "--drop", "grid",
                                  "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "target cannot be dropped" in r.output
    # a registry name resolves to a local dataset under LDD_DATA_ROOT
    reg = tmp_path / "datasets.toml"
    reg.write_text('[toy]\npath = "toy"\nrecipe = "make toy"\n')
    monkeypatch.setenv("LDD_DATASETS", str(reg))
    monkeypatch.setenv("LDD_DATA_ROOT", str(tmp_path / "root"))
    r = CliRunner().invoke(main, ["pretrain", "--dataset", "toy", "--out", str(tmp_path / "x")])
    assert r.exit_code == 1 and "make toy" in r.output
    (tmp_path / "root").mkdir()
    os.symlink(tiny, tmp_path / "root" / "toy")
    out = tmp_path / "reg"
    r = CliRunner().invoke(main, ["pretrain", "--dataset", "toy", "--out", str(out), "--steps", "2",
                                  "--log-every", "1", "--no-progress", "--holdout", "0"])
    assert r.exit_code == 0, r.output
    assert json.loads((out / "config.json").read_text())["dataset"]["source"].endswith("toy")
    # an existing run is not overwritten; --resume with a different setting is refused
    r = CliRunner().invoke(main, ["pretrain", "--dataset", "toy", "--out", str(out), "--steps", "2"])
    assert r.exit_code == 2 and "--resume" in r.output
    r = CliRunner().invoke(main, ["pretrain", "--dataset", "toy", "--out", str(out), "--lr", "0.5",
                                  "--resume"])
    assert r.exit_code == 2 and "lr" in r.output
    # resuming a finished run with more steps continues it
    r = CliRunner().invoke(main, ["pretrain", "--out", str(out), "--steps", "4", "--resume", "--no-progress"])
    assert r.exit_code == 0, r.output
    assert [row["step"] for row in read_metrics(out) if row["split"] == "train"] == [1, 2, 3, 4]


def test_nethack_beats_copying_on_held_out_games(tmp_path):
    """A short CPU run on NLE-recorded games; evaluation on 2 games it never trained on. (NLE's
    NetHackChallenge cannot be seeded, so the games differ between runs: 120 steps leave a margin.)"""
    from ldd_data.sources.nethack.record import record
    from ldd_data.sources.nethack.recordings import ingest_ttyrec
    record(tmp_path / "rec", 10, "walk", 0, 300, progress=False)
    ingest_ttyrec([tmp_path / "rec"], tmp_path / "ds", progress=False)
    # the default optimisation (lr, warm-up, cosine decay, --select best); a smaller model and batches
    res = pretrain(PretrainConfig(dataset=str(tmp_path / "ds"), out=str(tmp_path / "run"), steps=120,
                                  batch_size=8, seq_len=4, log_every=20, eval_every=60, eval_batches=6,
                                  holdout=0.2, progress=False, threads=1,
                                  model_args={"hidden": 64, "channels": 16}))
    cfg = json.loads((tmp_path / "run" / "config.json").read_text())
    assert cfg["dataset"]["eval"] == {"holdout": 0.2, "of": "train", "episodes": 2}
    assert cfg["model"]["encoder"] == "nethack"
    ev = res["eval"]
    assert ev["cells"] == 6 * 8 * 4 * 24 * 80
    assert ev["cell_acc"] > ev["copy_acc"], ev
    assert ev["changed_acc"] > 0.1, ev
    # against its prior (copying, and a cleared message row), the untrained model's scores at step 0:
    # on held-out games the loss falls well below it and no accuracy is lost
    prior = next(r for r in read_metrics(tmp_path / "run") if r["split"] == "eval" and r["step"] == 0)
    assert prior["map_acc"] == pytest.approx(prior["map_copy_acc"]), prior
    assert ev["loss"] < 0.5 * prior["loss"], (ev, prior)
    # the map rows, where the game's dynamics are: the keep/change gate learns which cells change
    # there (the hero's and the pet's old squares), so the map-row loss falls below a third of the
    # copying prior's (measured 0.0049 vs 0.0156), below what any context-free guess can score (0.0108,
    # about 2/3 of the prior's: the best change rate and new-id distribution, fitted to 12 walking
    # games). Its arg-max leaves copying on the map only later (at this size 0 changed map cells right
    # at 120 steps, 0.046 at 300: docs/training.md), so that is not asserted here.
    assert ev["map_loss"] < 0.4 * prior["map_loss"], (ev, prior)
    # training keeps what the prior gets right (within 0.1% of the cells: at this size a few cells of
    # the held-out games flip either way between runs; 1e-4 failed by 1e-6 on a loaded machine)
    assert ev["cell_acc"] >= prior["cell_acc"] - 1e-3, (ev, prior)
    for region in ("map", "message", "status"):
        assert 0 < ev[f"{region}_copy_acc"] <= 1 and f"{region}_changed_acc" in ev


def test_text_only_dataset_trains_the_text_model(tmp_path):
    """ALFWorld-shaped data (observation / admissible commands / goal, no grid): the default model
    is the text-only one and its target the next observation's tokens (padding not counted)."""
    from ldd_data import Episode, FieldSpec, TrajectoryWriter
    fields = [FieldSpec("observation", "string", (), "text", ""),
              FieldSpec("admissible", "string", (), "text", "")]
    with TrajectoryWriter(tmp_path / "ds", fields=fields) as w:
        for e in range(6):
            n = 6 + e
            obs = [f"you are in room {(e + t) % 5} and see a {'mug' if t % 2 else 'lamp'}" for t in range(n)]
            w.add_episode(Episode(steps={"observation": obs, "admissible": ["go north, go south"] * n},
                                  source="toy", goal=f"find the mug in room {e % 5}"))
    res = pretrain(small(dataset=str(tmp_path / "ds"), out=str(tmp_path / "run"), steps=40, text_len=12,
                         holdout=0.2, eval_every=0, model_args={"hidden": 32, "text_hidden": 16}))
    cfg = json.loads((tmp_path / "run" / "config.json").read_text())
    assert cfg["model"]["encoder"] == "text" and cfg["model"]["target"] == "observation"
    assert cfg["dataset"]["episode_text"] == ["goal"]
    rows = [r for r in read_metrics(tmp_path / "run") if r["split"] == "train"]
    assert rows[-1]["loss"] < rows[0]["loss"]
    # 9 tokens per observation ("you are in room k and see a x"), the 3 padding positions not counted
    assert rows[0]["cells"] % 9 == 0
    assert res["eval"]["cells"] > 0


def test_pretrain_from_a_hub_repo_id(tiny, tmp_path):
    """A repo id goes through huggingface_hub's real lookup (offline, from a cache laid out as it
    writes one; the Hub itself cannot be reached here)."""
    import ldd_data
    from ldd_data.hub import export_hf
    from tests.conftest import hub_cache
    export_hf(ldd_data.open(tiny), tmp_path / "export")
    cache = hub_cache(tmp_path, tmp_path / "export", "ldd-test/synthetic")
    env = dict(os.environ, PYTHONPATH=str(ROOT), HF_HUB_CACHE=str(cache), HF_HUB_OFFLINE="1")
    r = subprocess.run([sys.executable, "-m", "ldd_train.cli", "pretrain", "--dataset", "ldd-test/synthetic",
                        "--out", str(tmp_path / "run"), "--steps", "3", "--log-every", "1", "--seq-len", "4",
                        "--holdout", "0.25", "--eval-batches", "1", "--no-progress", "--threads", "1"],
                       env=env, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    cfg = json.loads((tmp_path / "run" / "config.json").read_text())
    assert cfg["dataset"]["source"] == "ldd-test/synthetic" and cfg["dataset"]["fields"] == ["grid", "note"]
    assert [row["step"] for row in read_metrics(tmp_path / "run") if row["split"] == "train"] == [1, 2, 3]


def test_held_out_episodes_never_reach_training(tiny, tmp_path):
    from ldd_train.data import WindowStream
    from ldd_train.loops.pretrain import episode_sets
    import ldd_data
    ds = ldd_data.open(tiny)
    train, held = episode_sets(ds, small(dataset=tiny, holdout=0.25))
    assert len(held["episodes"]) == 2 and not set(train["episodes"]) & set(held["episodes"])
    s = WindowStream(ds, 4, 5, mode="random", episodes=train["episodes"], num_batches=20, prefetch=0)
    assert s.num_episodes == len(train["episodes"]) == 6
    seen = {int(e) for b in s for e in b["episode_id"].flatten().tolist() if e >= 0}
    assert seen and seen <= set(train["episodes"])
    with pytest.raises(KeyError, match="no episodes"):
        WindowStream(ds, 4, 5, episodes=[999])


def test_evaluate_a_teacher_on_another_dataset(tiny, tmp_path):
    """`ldd-train evaluate` scores a teacher on data it never saw, with the teacher's own vocabularies,
    and refuses a dataset without the fields the model reads."""
    pretrain(small(dataset=tiny, out=str(tmp_path / "run"), steps=60))
    other = synthetic.make(tmp_path / "other", 8, 12, seed=5)
    r = CliRunner().invoke(main, ["evaluate", "--model", str(tmp_path / "run" / "teacher.pt"),
                                  "--dataset", other,
                                  "--batches", "4", "--batch-size", "8"])
    assert r.exit_code == 0, r.output
    ev = json.loads(r.output.strip().splitlines()[-1])
    assert ev["cells"] == 4 * 8 * 4 * 36
    assert ev["copy_acc"] == pytest.approx(34 / 36, abs=0.01)
    assert ev["cell_acc"] > ev["copy_acc"]
    from ldd_data import Episode, FieldSpec, TrajectoryWriter
    with TrajectoryWriter(tmp_path / "bare", fields=[FieldSpec("grid", "uint8", (6, 6), "grid", "")]) as w:
        grid = synthetic.episode("up", (0, 0), 6, (1, 1)).steps["grid"]
        w.add_episode(Episode(steps={"grid": grid}, source="t"))
    r = CliRunner().invoke(main, ["evaluate", "--model", str(tmp_path / "run" / "teacher.pt"),
                                  "--dataset", str(tmp_path / "bare")])
    assert r.exit_code == 1 and "note" in r.output and "does not have" in r.output
