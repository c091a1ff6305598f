"""`pipelines/paper.py --budget smoke` end to end on messenger-stage1 with one seed of ldd and of the two
pretrained baselines built from several commands (inverse: base agent -> rollouts -> idm -> label ->
bc -> rl; vae: pretrain --objective vae -> rl), compare naming those ``--method rl`` runs vae and
inverse; and a rerun that skips every stage. (``rl`` itself runs as the inverse baseline's base agent;
the full method list is left out to keep the test at a few minutes of CPU.)"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from PIL import Image

from ldd_train.rl.methods import METHODS

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
STAGES = ["demonstrations", "teacher", "vae-teacher", "ldd-s0", "inverse-s0.base", "inverse-s0.rollouts",
          "inverse-s0.idm", "inverse-s0.label", "inverse-s0.bc", "inverse-s0", "vae-s0", "compare"]


def paper(out: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "pipelines" / "paper.py"), "--env", "messenger-stage1",
                           "--methods", "ldd,inverse,vae", "--seeds", "1", "--budget", "smoke",
                           "--out", str(out)],
                          capture_output=True, text=True, cwd=ROOT, timeout=900, env=ENV)


def test_smoke_budget_end_to_end_and_resumed(tmp_path):
    out = tmp_path / "paper"
    res = paper(out)
    assert res.returncode == 0, res.stdout + res.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["budget"]["frames"] == 64 and summary["config"]["budget"] == "smoke"
    assert summary["stages"] == dict.fromkeys(STAGES, "ran")
    assert json.loads((out / "demos" / "manifest.json").read_text())["counts"]["episodes"] == 16
    assert (out / "teacher" / "teacher.pt").is_file() and (out / "vae-teacher" / "teacher.pt").is_file()
    assert json.loads((out / "vae-teacher" / "config.json").read_text())["config"]["objective"] == "vae"
    # the inverse chain: the base agent's 8 rollouts with actions, the demonstrations labelled by its idm
    inv = out / "inverse" / "s0"
    assert json.loads((inv / "rollouts" / "manifest.json").read_text())["counts"]["episodes"] == 8
    labels = json.loads((out / "demos" / "labels" / "idm-s0" / "labels.json").read_text())
    assert labels["model"]["run"] == str((inv / "idm").resolve()) and labels["n_actions"] == 5
    bc = json.loads((inv / "bc" / "config.json").read_text())["config"]
    assert bc["labels"] == "idm-s0" and bc["n_actions"] == 5
    configs = {m: json.loads((out / "rl" / f"{m}-s0" / "config.json").read_text())["config"]
               for m in ("ldd", "inverse", "vae")}
    assert configs["ldd"]["method"] == "ldd" and configs["ldd"]["teacher"]
    assert configs["inverse"]["method"] == "rl"
    assert configs["inverse"]["init"] == str(inv.resolve() / "bc" / "agent.pt")
    assert configs["vae"]["method"] == "rl"
    assert configs["vae"]["init"] == str((out / "vae-teacher" / "teacher.pt").resolve())
    assert all(c["frames"] == 64 and not c["teacher"] for m, c in configs.items() if m != "ldd")
    report = json.loads((out / "report" / "report.json").read_text())
    groups = report["sections"]["rl"]["groups"]
    assert list(groups) == ["ldd", "inverse", "vae"]  # the --method rl runs named by their --init file
    for g in groups.values():
        final = g["eval_win_rate"]["final"]
        assert final["runs"] == 1 and 0 <= final["ci_low"] <= final["iqm"] <= final["ci_high"] <= 1
        assert g["eval_win_rate"]["final_x"] == 64
    assert summary["final_win_rate"]["vae"] == groups["vae"]["eval_win_rate"]["final"]
    assert report["title"].startswith("messenger-stage1, budget smoke")
    with Image.open(out / "report" / "eval_win_rate.png") as im:
        assert im.size == (640, 400)
    again = paper(out)
    assert again.returncode == 0, again.stdout + again.stderr
    stages = json.loads((out / "summary.json").read_text())["stages"]
    assert list(stages) == STAGES and all(v.startswith("skipped") for v in stages.values()), stages


def test_unknown_method_is_one_line():
    res = subprocess.run([sys.executable, str(ROOT / "pipelines" / "paper.py"), "--methods", "rl,bogus",
                          "--budget", "smoke", "--out", "/nonexistent/x"], capture_output=True, text=True,
                         cwd=ROOT, env=ENV)
    assert res.returncode == 1
    known = sorted({*METHODS, "inverse", "vae"})
    assert res.stderr.strip().splitlines() == [
        f"paper.py: unknown --methods bogus; known: {', '.join(known)}"]
