"""Pretraining's optimisation and reporting: the learning-rate schedule and weight-decay groups, the
held-out checkpoint selection behind teacher.pt (--select best|last), the scores per screen region,
the progress bar's figures and the defaults --help shows."""
from __future__ import annotations

import dataclasses
import json
import math

import pytest
import torch
from click.testing import CliRunner

import synthetic
from ldd_train.cli import main
from ldd_train.config import PretrainConfig
from ldd_train.loops.pretrain import METRIC_COLUMNS, pretrain, progress_fields, select_teacher
from ldd_train.models import DynamicsModel, FieldInfo, load_model
from ldd_train.models.nethack import NetHackEncoder
from ldd_train.objectives import dynamics_terms
from ldd_train.optimisation import lr_factor, parameter_groups, warmup_steps
from ldd_train.runs import read_metrics


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return synthetic.make(tmp_path_factory.mktemp("syn") / "ds", 8, 12)


def small(**kw) -> PretrainConfig:
    base = dict(batch_size=8, seq_len=4, lr=3e-3, log_every=5, eval_every=5, eval_batches=2, holdout=0.25,
                progress=False, threads=1, checkpoint_every=5, keep_checkpoints=0,
                model_args={"hidden": 32, "channels": 16, "text_hidden": 16},
                head_args={"hidden": 32, "coarse": 4})
    base.update(kw)
    return PretrainConfig(**base)


def test_schedule_warms_up_then_decays_to_the_final_fraction():
    f = [lr_factor(s, 100, "cosine", warmup=10, final=0.1) for s in range(100)]
    assert f[0] == pytest.approx(0.1) and f[9] == pytest.approx(1.0)      # linear warm-up
    assert f[10] == pytest.approx(1.0) and f[-1] == pytest.approx(0.1)   # cosine from 1 to 0.1
    assert all(a >= b for a, b in zip(f[10:], f[11:]))
    assert f[55] == pytest.approx(0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * 45 / 89)))
    lin = [lr_factor(s, 11, "linear", warmup=0, final=0.0) for s in range(11)]
    assert lin == pytest.approx([1 - s / 10 for s in range(11)])
    assert {lr_factor(s, 50, "constant", warmup=0) for s in range(50)} == {1.0}
    assert warmup_steps(0.05, 1000) == 50 and warmup_steps(10, 1000) == 10 and warmup_steps(0, 9) == 0


def test_weight_decay_spares_biases_embeddings_and_the_copy_prior():
    fields = {"tty_chars": FieldInfo("grid", "uint8", (24, 80), classes=256)}
    for decoder in ("copy", "gate"):
        model = DynamicsModel("nethack", fields, "tty_chars", {"hidden": 32, "channels": 8},
                              {"hidden": 16, "decoder": decoder})
        decayed, kept = (set(map(id, g["params"])) for g in parameter_groups(model, 0.1))
        names = {id(p): n for n, p in model.named_parameters()}
        assert not decayed & kept and len(decayed | kept) == len(names)
        assert id(model.encoder.char_emb.weight) in kept
        assert id(model.encoder.screen_conv.weight) in decayed and id(model.encoder.screen_conv.bias) in kept
        if decoder == "copy":
            assert id(model.dynamics.copy_gain) in kept and id(model.dynamics.mlp[0].weight) in decayed
        else:   # the keep gate's bias (its "keep" prior) is not decayed
            assert id(model.dynamics.keep.bias) in kept and id(model.dynamics.keep.weight) in decayed
            assert id(model.dynamics.base.mlp[0].weight) in decayed


def test_region_scores_count_the_rows_they_name():
    # 2 frames of a 24x80 screen: one message letter cleared (predicted), one map cell moved (missed),
    # one status digit changed (predicted wrong)
    prev = torch.full((1, 2, 24, 80), 32)
    prev[0, :, 0, 3] = ord("I")
    target = prev.clone()
    target[0, 0, 0, 3] = 32
    target[0, 1, 5, 5] = ord("@")
    target[0, 1, 23, 70] = ord("7")
    pred = prev.clone()
    pred[0, 0, 0, 3] = 32
    pred[0, 1, 23, 70] = ord("8")
    logits = torch.nn.functional.one_hot(pred, 256).float()
    t = dynamics_terms(logits, target, prev, torch.ones(1, 2, dtype=torch.bool),
                       regions=NetHackEncoder.regions("tty_chars"))
    cells = 2 * 24 * 80
    assert t["cells"] == cells and t["changed"] == 3
    assert t["message_cells"] == 160 and t["map_cells"] == 2 * 21 * 80 and t["status_cells"] == 320
    assert t["message_acc"].item() == pytest.approx(1.0)
    assert t["message_copy_acc"].item() == pytest.approx(159 / 160)
    assert t["message_changed_acc"].item() == pytest.approx(1.0)
    assert t["map_acc"].item() == pytest.approx(1 - 1 / 3360) and t["map_changed_acc"].item() == 0
    assert t["status_acc"].item() == pytest.approx(319 / 320) and t["status_changed_acc"].item() == 0
    assert t["cell_acc"].item() == pytest.approx((cells - 2) / cells)
    assert t["changed_acc"].item() == pytest.approx(1 / 3) and t["kept_acc"].item() == pytest.approx(1.0)
    assert NetHackEncoder.regions("tty_colors") == {}


def test_select_best_writes_the_best_held_out_checkpoint_as_teacher(tiny, tmp_path):
    run = tmp_path / "run"
    res = pretrain(small(dataset=tiny, out=str(run), steps=20))
    rows = [r for r in read_metrics(run) if r["split"] == "eval"]
    assert [r["step"] for r in rows] == [0, 5, 10, 15, 20]   # step 0: the untrained model (the prior)
    assert rows[0]["cell_acc"] == pytest.approx(rows[0]["copy_acc"])   # whose prior is copying
    rows = rows[1:]   # never a teacher candidate
    top = max(r["cell_acc"] for r in rows)
    best = [r for r in rows if r["cell_acc"] == top][-1]   # ties: the later step
    chosen = res["teacher"]
    assert chosen["step"] == best["step"] and chosen["select"] == "best"
    assert chosen["eval"]["cell_acc"] == pytest.approx(best["cell_acc"])
    assert json.loads((run / "result.json").read_text())["teacher"]["step"] == best["step"]
    saved = json.loads((run / "config.json").read_text())
    assert saved["teacher"] == {"step": best["step"], "select": "best"}
    # the teacher's weights are the checkpoint's of that step, not the last step's (unless best is last)
    teacher = load_model(run / "teacher.pt")
    ck = torch.load(run / "checkpoints" / str(int(best["step"])) / "state.pt", weights_only=True)["model"]
    for k, v in teacher.state_dict().items():
        assert torch.equal(v, ck[k]), k
    cfg = json.loads((run / "config.json").read_text())["config"]
    assert {k: cfg[k] for k in ("select", "schedule", "warmup", "lr_final", "weight_decay")} == {
        "select": "best", "schedule": "cosine", "warmup": 0.05, "lr_final": 0.1, "weight_decay": 0.0}
    lrs = [r["lr"] for r in read_metrics(run) if r["split"] == "train"]
    # 1 warm-up step (5% of 20), then cosine from step 1 to 19
    assert lrs == pytest.approx([3e-3 * lr_factor(s - 1, 20, "cosine", 1, 0.1) for s in (5, 10, 15, 20)])
    assert lrs[-1] == pytest.approx(3e-4)


def test_select_best_takes_an_earlier_step_when_held_out_scores_fall(tiny, tmp_path, monkeypatch):
    """Held-out scores made to fall after each evaluation: teacher.pt holds step 5's weights (step 0,
    the untrained model, scores best but is never chosen)."""
    import ldd_train.loops.pretrain as loop
    real, calls = loop.evaluate, []

    def falling(*a, **kw):
        out = real(*a, **kw)
        calls.append(out["cell_acc"])
        return {**out, "cell_acc": out["cell_acc"] - 0.01 * len(calls)}
    monkeypatch.setattr(loop, "evaluate", falling)
    run = tmp_path / "run"
    res = pretrain(small(dataset=tiny, out=str(run), steps=15))
    assert res["teacher"]["step"] == 5 and res["steps"] == 15 and len(calls) == 4   # steps 0, 5, 10, 15
    assert res["teacher"]["eval"]["cell_acc"] == pytest.approx(calls[1] - 0.02)
    ck5 = torch.load(run / "checkpoints" / "5" / "state.pt", weights_only=True)["model"]
    ck15 = torch.load(run / "checkpoints" / "15" / "state.pt", weights_only=True)["model"]
    teacher = load_model(run / "teacher.pt").state_dict()
    assert all(torch.equal(v, ck5[k]) for k, v in teacher.items())
    assert not all(torch.equal(v, ck15[k]) for k, v in teacher.items())
    assert json.loads((run / "config.json").read_text())["teacher"] == {"step": 5, "select": "best"}


def test_select_last_keeps_the_last_weights(tiny, tmp_path):
    run = tmp_path / "run"
    res = pretrain(small(dataset=tiny, out=str(run), steps=10, select="last", schedule="constant", warmup=0))
    assert res["teacher"] == {"step": 10, "select": "last", "eval": res["eval"]}
    ck = torch.load(run / "checkpoints" / "10" / "state.pt", weights_only=True)["model"]
    assert all(torch.equal(v, ck[k]) for k, v in load_model(run / "teacher.pt").state_dict().items())
    assert {r["lr"] for r in read_metrics(run) if r["split"] == "train"} == {3e-3}


def test_select_teacher_rule():
    best = {"step": 5, "score": 0.9, "eval": {"cell_acc": 0.9}}
    assert select_teacher("best", 10, {"cell_acc": 0.8}, best)["step"] == 5
    assert select_teacher("best", 10, {"cell_acc": 0.95}, best)["step"] == 10
    assert select_teacher("last", 10, {"cell_acc": 0.8}, best)["step"] == 10
    assert select_teacher("best", 10, {}, {})["select"] == "last (no evaluation)"


def test_progress_bar_shows_changed_cells_and_held_out_against_copying():
    s = {"loss": 0.5, "cell_acc": 0.99, "copy_acc": 0.98, "changed_acc": 0.25}
    assert progress_fields(s, {}) == {"loss": "0.500", "acc": "0.9900", "copy": "0.9800", "chg": "0.250"}
    out = progress_fields(s, {"cell_acc": 0.995, "copy_acc": 0.99, "changed_acc": 0.4})
    assert out["eval"] == "0.9950/0.9900" and out["eval_chg"] == "0.400" and "map" not in out
    screen = progress_fields({**s, "map_acc": 0.999, "map_copy_acc": 0.998}, {})
    assert screen["map"] == "0.9990/0.9980"
    for c in ("map_acc", "map_copy_acc", "message_acc", "status_copy_acc", "changed_acc", "kept_acc", "lr"):
        assert c in METRIC_COLUMNS


def test_help_shows_every_default_and_lists_real_commands():
    r = CliRunner().invoke(main, ["pretrain", "--help"], terminal_width=200)
    assert r.exit_code == 0
    lines = [" ".join(x.split()) for x in r.output.split("\n  --")[1:]]
    for f in dataclasses.fields(PretrainConfig):
        flag = f.name.replace("_", "-")
        line = next(x for x in lines if x.startswith(flag + " ") or x.startswith(flag + "/"))
        assert "[default: " in line, line
    assert "[default: 1000]" in r.output and "[default: best]" in r.output
    assert "[default: --progress]" in r.output
    r = CliRunner().invoke(main, ["--help"], terminal_width=200)
    listed = [ln.split()[0] for ln in r.output.split("Commands:")[1].splitlines() if ln.strip()]
    assert "pretrain" in listed
    for name in listed:
        assert CliRunner().invoke(main, [name, "--help"]).exit_code == 0, name


def test_message_row_cells_see_their_characters_but_rep_does_not():
    """The decoder's message-row cells get the characters on that row (a letter there is cleared on
    the next step, nearly always); ``rep`` reads language through the text fields only, and with
    ``message`` dropped the row reaches nothing."""
    g = torch.Generator().manual_seed(0)
    fields = {"tty_chars": FieldInfo("grid", "uint8", (24, 80), classes=256),
              "message": FieldInfo("text", "int64", (6,), vocab_size=20)}
    obs = {"tty_chars": torch.randint(32, 127, (2, 3, 24, 80), generator=g, dtype=torch.uint8),
           "message": torch.randint(2, 20, (2, 3, 6), generator=g)}
    other = {k: v.clone() for k, v in obs.items()}
    other["tty_chars"][:, :, 0] = 32
    for keep, differs in (({"message"}, True), (set(), False)):
        torch.manual_seed(0)
        model = DynamicsModel("nethack", {n: f for n, f in fields.items() if n in keep | {"tty_chars"}},
                              "tty_chars", {"hidden": 32, "channels": 8}).eval()
        with torch.no_grad():
            a, out_a = model(obs)
            b, out_b = model(other)
        assert torch.equal(out_a.rep, out_b.rep)
        assert (not torch.allclose(a[:, :, 0], b[:, :, 0])) == differs
        assert torch.allclose(a[:, :, 1:], b[:, :, 1:])


def test_ablation_table_means_over_seeds(tmp_path):
    """pipelines/nethack-ablation.py: one row per condition, mean and sd over its seeds' last held-out
    evaluation; last line JSON."""
    import subprocess
    import sys
    from pathlib import Path
    keys = ("cell_acc", "copy_acc", "map_acc", "map_copy_acc", "map_changed_acc", "changed_acc",
            "message_acc", "status_acc")
    for name, accs in (("full", (0.990, 0.994)), ("no-message", (0.980, 0.982))):
        for seed, a in enumerate(accs):
            run = tmp_path / f"{name}-seed{seed}"
            run.mkdir()
            result = {"eval": dict.fromkeys(keys, a), "frames_per_s": 10.0}
            (run / "result.json").write_text(json.dumps(result))
            (run / "config.json").write_text(json.dumps({"config": {"steps": 80}}))
    script = Path(__file__).resolve().parents[2] / "pipelines" / "nethack-ablation.py"
    out = subprocess.run([sys.executable, str(script), str(tmp_path)], capture_output=True, text=True,
                         check=True).stdout.splitlines()
    assert out[0].startswith("| model | seeds | cells | copy | map rows")
    assert out[2].startswith("| full | 2 | 0.9920 ± 0.0028 |")
    assert out[3].startswith("| no-msg | 2 | 0.9810 ±")
    rows = json.loads(out[-1])["rows"]
    assert set(rows) == {"full", "no-msg"} and rows["full"]["map_acc"]["mean"] == pytest.approx(0.992)
    assert rows["full"]["steps"] == 80 and rows["full"]["frames_per_s"] == 10.0


def test_the_gate_scores_sparsely_as_its_dense_log_probabilities():
    """The gated decoder's training path (z only where a cell changes or leans to a change) gives the
    loss, gradients and arg-max of its dense log-probabilities, which are normalised; a spec without a
    decoder (a file from before the gate) builds the copy decoder."""
    from ldd_train.models.dynamics import GatedCellDecoder
    from ldd_train.objectives.dynamics import counted_cells
    torch.manual_seed(0)
    fields = {"tty_chars": FieldInfo("grid", "uint8", (24, 80), classes=256),
              "tty_cursor": FieldInfo("scalar", "uint8", (2,))}
    model = DynamicsModel("nethack", fields, "tty_chars", {"hidden": 32, "channels": 8}, {"hidden": 16})
    assert isinstance(model.dynamics, GatedCellDecoder) and model.spec()["head"]["decoder"] == "gate"
    with torch.no_grad():   # some cells lean to a change, so both branches are met
        model.dynamics.keep.bias.fill_(0.3)
        model.dynamics.keep.weight.normal_(0, 0.5)
    obs = {"tty_chars": torch.randint(30, 60, (2, 3, 24, 80)).to(torch.uint8),
           "tty_cursor": torch.randint(0, 20, (2, 3, 2))}
    nxt = obs["tty_chars"].clone()
    flip = torch.rand(nxt.shape) < 0.2
    nxt[flip] = torch.randint(30, 60, (int(flip.sum()),)).to(torch.uint8)
    valid = torch.ones(2, 3, dtype=torch.bool)
    valid[1, 2] = False
    logits, _ = model(obs)
    assert torch.allclose(logits.exp().sum(-1), torch.ones(()), atol=1e-5)
    dense = dynamics_terms(logits, nxt, obs["tty_chars"], valid)
    dense["loss"].backward()
    grads = [p.grad.clone() for p in model.parameters()]
    model.zero_grad()
    scored, _ = model(obs, target=nxt, counted=counted_cells(nxt, valid))
    sparse = dynamics_terms(None, nxt, obs["tty_chars"], valid, scored=scored)
    sparse["loss"].backward()
    assert float(sparse["loss"].detach()) == pytest.approx(float(dense["loss"].detach()), rel=1e-5)
    assert 0 < float(dense["changed_right"]) and float(sparse["right"]) == float(dense["right"])
    assert float(sparse["changed_right"]) == float(dense["changed_right"])
    assert all(torch.allclose(a, p.grad, atol=1e-6) for a, p in zip(grads, model.parameters()))
    old = {**model.spec(), "head": {"hidden": 16}}
    assert type(DynamicsModel.from_spec(old).dynamics).__name__ == "CellDecoder"
