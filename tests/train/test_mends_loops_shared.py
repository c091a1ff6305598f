"""The training loops' shared parts after the review's mends: pretraining resolves its run and opens
its metrics with the harness's (one implementation; a resumed run from before the region losses
keeps its file's columns), ``resume_from`` returns what its callers use, and a training step's counted
cells are computed once (the same loss and tallies as when they were computed twice)."""
from __future__ import annotations

import csv

import pytest
import torch

import synthetic
from ldd_train import evaluation
from ldd_train.config import InputError, PretrainConfig
from ldd_train.loops.harness import resolve_run
from ldd_train.loops.pretrain import RESUMABLE_CHANGES, pretrain
from ldd_train.models import DynamicsModel, FieldInfo
from ldd_train.objectives import dynamics
from ldd_train.runs import Metrics, RunDir


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return synthetic.make(tmp_path_factory.mktemp("syn") / "ds", 8, 12)


def small(**kw) -> PretrainConfig:
    base = dict(batch_size=8, seq_len=4, log_every=2, eval_every=0, eval_batches=1, holdout=0.25,
                progress=False, threads=1, checkpoint_every=2, keep_checkpoints=0, prefetch=0,
                model_args={"hidden": 16, "channels": 8, "text_hidden": 8}, head_args={"hidden": 16})
    base.update(kw)
    return PretrainConfig(**base)


def header(path) -> list[str]:
    with open(path, newline="") as f:
        return next(csv.reader(f))


def test_metrics_with_fewer_ok_keeps_an_earlier_versions_columns(tmp_path):
    rd = RunDir(tmp_path / "r")
    m = Metrics(rd, ["loss", "acc"], tensorboard=False)
    m.log(1, "train", {"loss": 1.0, "acc": 0.5})
    m.log(2, "train", {"loss": 0.9, "acc": 0.6})
    m.close()
    with pytest.raises(ValueError, match="columns"):   # without it: this run's columns or nothing
        Metrics(rd, ["loss", "acc", "acc_loss"], resume_step=1, tensorboard=False)
    m = Metrics(rd, ["loss", "acc", "acc_loss"], resume_step=1, tensorboard=False, fewer_ok=True)
    m.log(2, "train", {"loss": 0.8, "acc": 0.7, "acc_loss": 0.1})
    m.close()
    assert (rd.path / "metrics.csv").read_text().splitlines() == [
        "step,split,loss,acc", "1,train,1.0,0.5", "2,train,0.8,0.7"]
    with pytest.raises(ValueError, match="columns"):   # more columns than this run's: still refused
        Metrics(rd, ["loss"], resume_step=1, tensorboard=False, fewer_ok=True)


def test_pretrain_resumes_a_run_with_fewer_metric_columns(tiny, tmp_path):
    out = tmp_path / "run"
    pretrain(small(dataset=tiny, out=str(out), steps=2))
    f = out / "metrics.csv"
    with open(f, newline="") as fh:
        rows = list(csv.DictReader(fh))
    older = [c for c in header(f) if not c.endswith("_loss") and c != "kept_acc"]
    with open(f, "w", newline="") as fh:   # as a run from before the region losses wrote it
        w = csv.DictWriter(fh, older, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    res = pretrain(small(dataset=tiny, out=str(out), steps=4), resume=True, changed={"steps"})
    assert res["steps"] == 4
    assert header(f) == older
    with open(f, newline="") as fh:
        steps = [int(r["step"]) for r in csv.DictReader(fh) if r["split"] == "train"]
    assert steps == [2, 4]


def test_pretrain_resolves_its_run_with_the_harness_rule(tiny, tmp_path):
    with pytest.raises(InputError, match="no such directory"):
        pretrain(small(dataset=tiny, out=str(tmp_path / "nope"), steps=1), resume=True)
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no run there"):
        pretrain(small(dataset=tiny, out=str(tmp_path / "empty"), steps=1), resume=True)
    out = tmp_path / "run"
    pretrain(small(dataset=tiny, out=str(out), steps=2, seed=3))
    cfg, run, start = resolve_run(PretrainConfig, small(dataset=tiny, out=str(out), steps=9, seed=0),
                                  {"steps"}, True, "pretrain", RESUMABLE_CHANGES)
    assert (cfg.steps, cfg.seed, start, run.path) == (9, 3, 2, out)   # the saved run wins but for --steps
    cfg, _, start = resolve_run(PretrainConfig, PretrainConfig(dataset="data/x/"), set(), False, "pretrain",
                                RESUMABLE_CHANGES)
    assert cfg.out == "runs/pretrain-x" and start is None


def gated_model_and_batch():
    g = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    model = DynamicsModel("nethack", {"tty_chars": FieldInfo("grid", "uint8", (24, 80), classes=256)},
                          "tty_chars", {"hidden": 16, "channels": 8})
    assert model.scores_sparsely and model.training
    chars = torch.randint(32, 127, (2, 4, 24, 80), generator=g, dtype=torch.uint8)
    chars[:, 1:, 2:] = chars[:, :1, 2:]   # most cells keep their id, as on a screen
    mask = torch.ones(2, 4, dtype=torch.bool)
    mask[1, 3] = False
    done = torch.zeros(2, 4, dtype=torch.bool)
    done[0, 1] = True
    return model, {"tty_chars": chars, "mask": mask, "done": done}


def test_a_training_step_counts_its_cells_once_with_the_same_numbers(monkeypatch):
    model, batch = gated_model_and_batch()
    # the terms as the step computed them before: counted cells again inside dynamics_terms
    nxt, prev = batch["tty_chars"][:, 1:], batch["tty_chars"][:, :-1]
    valid = dynamics.valid_transitions(batch["mask"], batch["done"])
    counted = dynamics.counted_cells(nxt, valid, None)
    scored, _ = model({"tty_chars": prev}, None, batch["done"][:, :-1], target=nxt, counted=counted)
    want = dynamics.dynamics_terms(None, nxt, prev, valid, scored=scored)
    calls, original = [], dynamics.counted_cells

    def counting(*a, **kw):
        calls.append(1)
        return original(*a, **kw)

    monkeypatch.setattr(dynamics, "counted_cells", counting)
    monkeypatch.setattr(evaluation, "counted_cells", counting)
    got = evaluation.batch_terms(model, batch, "tty_chars", model.inputs, 0, None, "cpu")
    assert len(calls) == 1
    assert set(got) == set(want)
    for k in want:
        assert torch.equal(got[k], want[k]), k
    assert float(got["cells"]) == 4 * 24 * 80   # two transitions of each window: one ends, one is padding
    got["loss"].backward()   # the loss still carries its gradient
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.parameters())
