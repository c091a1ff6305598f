"""benchmarks/pretrain_speed.py's report: the parameters of the variants that ran (none of
torch.compile under --no-compile), one table line a variant with its verdict (the JSON line holds
the details, so nothing is printed twice), and the correct / as-accurate rule shared by every variant."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
from torch import nn

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "pretrain_speed.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("pretrain_speed", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def row(loss: float, acc: float, fps: float, ratio: float) -> dict:
    return {"first_loss": loss, "frames_per_s": fps, "ratio_to_ours": ratio,
            "held_out_batch": {"loss": loss, "cell_acc": acc, "copy_acc": acc}}


def test_parameters_name_only_the_variants_that_ran(bench):
    models = {"ours": nn.Linear(3, 2), "ours+channels_last": nn.Linear(3, 2),
              "upstream_head": nn.Linear(5, 5)}
    report = {n: {} for n in models}
    assert bench.parameters(models, report) == {"ours": 8, "ours+channels_last": 8, "upstream_head": 30}
    report["ours+compile"] = {"error": "did not finish in 5 s"}
    assert bench.parameters(models, report)["ours+compile"] == 8


def test_judge_and_one_table_line_a_variant(bench):
    plain = row(2.0, 0.9, 10.0, 1.0)
    report = {"ours": plain, "ours+bf16_autocast": row(2.03, 0.897, 5.0, 0.5),
              "ours+channels_last": row(2.001, 0.9, 11.0, 1.1), "upstream_head": row(5.0, 0.5, 1.0, 0.1),
              "ours+compile": {"error": "exit 1: no compiler"}}
    bench.judge(plain, 2.0, plain["held_out_batch"], False)
    bench.judge(report["ours+bf16_autocast"], 2.0, plain["held_out_batch"], True)   # 2% of the loss
    bench.judge(report["ours+channels_last"], 2.0, plain["held_out_batch"], False)  # 1e-4 of it
    assert (plain["correct"], plain["as_accurate"]) == (True, True)
    bf16 = report["ours+bf16_autocast"]
    assert (bf16["correct"], bf16["as_accurate"]) == (True, False)
    assert report["ours+channels_last"]["correct"] is False
    lines = bench.table(report)
    assert len(lines) == 1 + len(report)
    for name, line in zip(report, lines[1:]):
        assert line.split()[0] == name
    assert lines[1].endswith("correct, as accurate") and lines[2].endswith("correct, NOT as accurate")
    assert lines[3].endswith("NOT correct, as accurate") and lines[4].endswith("another model")
    assert lines[5].endswith("exit 1: no compiler")
    assert sum("{" in line for line in lines) == 0   # the details are the JSON line's alone
