"""`pipelines/paper.py --budget smoke` end to end on messenger-stage1 (demonstrations, teacher, rl and
ldd x 1 seed, compare), a method still being built reported as not available, and a rerun that
skips every stage."""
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
# a method another session is building: the pipeline must say it is not there yet (while it is not)
PLANNED = [m for m in ("inverse", "vae") if m not in METHODS][:1]


def paper(out: Path) -> subprocess.CompletedProcess:
    methods = ",".join(["rl", "ldd", *PLANNED])
    return subprocess.run([sys.executable, str(ROOT / "pipelines" / "paper.py"), "--env", "messenger-stage1",
                           "--methods", methods, "--seeds", "1", "--budget", "smoke", "--out", str(out)],
                          capture_output=True, text=True, cwd=ROOT, timeout=900, env=ENV)


def test_smoke_budget_end_to_end_and_resumed(tmp_path):
    out = tmp_path / "paper"
    res = paper(out)
    assert res.returncode == 0, res.stdout + res.stderr
    for m in PLANNED:
        assert f"{m}: not available yet" in res.stdout and f"  {m:<16} not available yet" in res.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["budget"]["frames"] == 64 and summary["config"]["budget"] == "smoke"
    assert summary["stages"] == {"demonstrations": "ran", "teacher": "ran", "rl-s0": "ran", "ldd-s0": "ran",
                                 "compare": "ran"}
    assert set(summary["not_available"]) == set(PLANNED)
    assert json.loads((out / "demos" / "manifest.json").read_text())["counts"]["episodes"] == 16
    assert (out / "teacher" / "teacher.pt").is_file()
    for m in ("rl", "ldd"):
        cfg = json.loads((out / "rl" / f"{m}-s0" / "config.json").read_text())["config"]
        assert cfg["method"] == m and cfg["frames"] == 64
        assert bool(cfg["teacher"]) == (m != "rl")
    report = json.loads((out / "report" / "report.json").read_text())
    groups = report["sections"]["rl"]["groups"]
    assert list(groups) == ["rl", "ldd"]
    for g in groups.values():
        final = g["eval_win_rate"]["final"]
        assert final["runs"] == 1 and 0 <= final["ci_low"] <= final["iqm"] <= final["ci_high"] <= 1
        assert g["eval_win_rate"]["final_x"] == 64
    assert summary["final_win_rate"]["ldd"] == groups["ldd"]["eval_win_rate"]["final"]
    assert report["title"].startswith("messenger-stage1, budget smoke")
    with Image.open(out / "report" / "eval_win_rate.png") as im:
        assert im.size == (640, 400)
    again = paper(out)
    assert again.returncode == 0, again.stdout + again.stderr
    stages = json.loads((out / "summary.json").read_text())["stages"]
    assert all(v.startswith("skipped") for v in stages.values()), stages


def test_unknown_method_is_one_line():
    res = subprocess.run([sys.executable, str(ROOT / "pipelines" / "paper.py"), "--methods", "rl,bogus",
                          "--budget", "smoke", "--out", "/nonexistent/x"], capture_output=True, text=True,
                         cwd=ROOT, env=ENV)
    assert res.returncode == 1
    assert res.stderr.strip().splitlines() == [
        f"paper.py: unknown --methods bogus; known: {', '.join(sorted(METHODS))} (planned: inverse, vae)"]
