"""`ldd-train compare` on synthetic run directories whose numbers are known: the IQM and intervals
are rliable's (called directly here with the same seed), final and AUC worked out by hand, the figures
valid PNGs of the size asked and SVGs beside them, bad input one Error: line."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image
from rliable import library as rly
from rliable import metrics

from ldd_train.analysis import CompareConfig, compare
from ldd_train.cli import main

EVAL_HEAD = ["step", "split", "frames", "episodes", "win_rate", "win_low", "win_high", "mean_return",
             "mean_length"]
FINAL = {"rl": [0.1, 0.2, 0.3, 0.9], "ldd": [0.6, 0.7, 0.8, 0.8]}


def write_csv(path, head, rows):
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(head)
        w.writerows(rows)


def rl_run(root, method, seed, final, frames=(0, 100, 200)):
    """Win rate 0, final/2, final at frames 0, 100, 200 (greedy); sampled rows hold other numbers."""
    run = root / f"{method}-s{seed}"
    run.mkdir(parents=True)
    cfg = {"config": {"env": "messenger-stage1", "method": method, "algo": "ppo", "seed": seed,
                      "frames": 200}}
    (run / "config.json").write_text(json.dumps(cfg))
    rows = []
    for i, (f, w) in enumerate(zip(frames, [0.0, final / 2, final])):
        rows.append([i, "greedy", f, 10, w, 0, 1, 2 * w - 1, 5])
        rows.append([i, "sampled", f, 10, 0.5, 0, 1, 0.0, 5])
    write_csv(run / "eval.csv", EVAL_HEAD, rows)
    write_csv(run / "metrics.csv", ["step", "split", "frames", "return"],
              [[i, "train", f, -1 + i * 0.1] for i, f in enumerate((50, 100, 150, 200))])
    return run


def pretrain_run(root, name, seed, drop=()):
    run = root / name
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"config": {"dataset": "d", "seed": seed, "steps": 30,
                                                            "drop": list(drop)}}))
    head = ["step", "split", "loss", "cell_acc", "changed_acc", "copy_acc"]
    rows = [[10, "train", 1, 0.5, 0.1, 0.9]]
    rows += [[s, "eval", 1, 0.9 + s / 1000, s / 100, 0.9] for s in (10, 20, 30)]
    write_csv(run / "metrics.csv", head, rows)
    return run


@pytest.fixture
def runs(tmp_path):
    for method, finals in FINAL.items():
        for seed, v in enumerate(finals):
            rl_run(tmp_path / "runs", method, seed, v)
    return tmp_path / "runs"


def rliable_iqm(values, reps, seed):
    scores = np.array(values, dtype=float).reshape(-1, 1)
    np.random.seed(seed)  # rliable resamples with the global generator, whatever random_state says
    point, interval = rly.get_interval_estimates(
        {"m": scores}, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=reps,
        random_state=np.random.RandomState(seed))
    return point["m"][0], interval["m"][0, 0], interval["m"][1, 0]


def test_table_numbers_are_rliables(runs, tmp_path):
    out = tmp_path / "report"
    rep = compare(CompareConfig(runs=[str(runs)], out=str(out), reps=500, band_reps=50, seed=3,
                                plots=False))
    groups = rep["sections"]["rl"]["groups"]
    assert list(groups) == ["rl", "ldd"]  # the paper's order
    rl = groups["rl"]["eval_win_rate"]
    assert rl["seeds"] == [0, 1, 2, 3] and rl["final_x"] == 200
    assert rl["final"]["values"] == FINAL["rl"]
    # IQM of 0.1, 0.2, 0.3, 0.9: the mean of the middle two
    assert rl["final"]["iqm"] == pytest.approx(0.25) and rl["final"]["mean"] == pytest.approx(0.375)
    iqm, low, high = rliable_iqm(FINAL["rl"], 500, 3)
    assert (rl["final"]["iqm"], rl["final"]["ci_low"], rl["final"]["ci_high"]) == (iqm, low, high)
    assert low < iqm < high
    # AUC of (0, 0), (100, v/2), (200, v) over a span of 200 frames: v / 2
    assert rl["auc"]["values"] == pytest.approx([v / 2 for v in FINAL["rl"]])
    auc = rliable_iqm([v / 2 for v in FINAL["rl"]], 500, 3)
    assert (rl["auc"]["iqm"], rl["auc"]["ci_low"], rl["auc"]["ci_high"]) == pytest.approx(auc)
    ldd = groups["ldd"]["eval_win_rate"]
    assert ldd["final"]["iqm"] == pytest.approx(0.75)
    assert groups["ldd"]["eval_return"]["final"]["values"] == pytest.approx([2 * v - 1 for v in FINAL["ldd"]])
    md = (out / "report.md").read_text()
    e = ldd["final"]
    assert (f"| ldd (LDD) | 4 | 0.750 [{e['ci_low']:.3f}, {e['ci_high']:.3f}] | 0.725 | 200 | "
            f"0.375 [{ldd['auc']['ci_low']:.3f}, {ldd['auc']['ci_high']:.3f}] |") in md
    assert json.loads((out / "report.json").read_text())["sections"]["rl"]["groups"]["ldd"] == groups["ldd"]
    # the band: pointwise IQM over seeds
    assert rl["curve"]["iqm"] == pytest.approx([0.0, 0.125, 0.25])
    band = rl["curve"]
    assert all(lo <= m <= hi for lo, m, hi in zip(band["low"], band["iqm"], band["high"]))
    # sampled mode reads the other rows
    rep = compare(CompareConfig(runs=[str(runs)], out=str(tmp_path / "s"), mode="sampled", reps=100,
                                band_reps=50, plots=False))
    assert rep["sections"]["rl"]["groups"]["rl"]["eval_win_rate"]["final"]["values"] == [0.5] * 4


def test_points_over_training(runs, tmp_path):
    """--points N (what the removed pipelines/rl_table.py printed): the IQM [CI] at N evaluations spread
    from the first to the last any method has; a method not evaluated at one of them has '-' there."""
    rep = compare(CompareConfig(runs=[str(runs)], out=str(tmp_path / "p"), points=3, reps=300, band_reps=50,
                                seed=1, plots=False))
    pts = rep["sections"]["rl"]["groups"]["rl"]["eval_win_rate"]["points"]
    assert list(pts) == ["0", "100", "200"]
    assert pts["100"]["values"] == pytest.approx([v / 2 for v in FINAL["rl"]])
    got = tuple(pts["100"][k] for k in ("iqm", "ci_low", "ci_high"))
    assert got == pytest.approx(rliable_iqm([v / 2 for v in FINAL["rl"]], 300, 1))
    assert pts["200"] == rep["sections"]["rl"]["groups"]["rl"]["eval_win_rate"]["final"]  # the last: final
    rl_run(runs, "reward", 0, 0.6, frames=(0, 150, 300))
    res = CliRunner().invoke(main, ["compare", str(runs), "--out", str(tmp_path / "r"), "--points", "5",
                                    "--reps", "100", "--band-reps", "50", "--no-plots"])
    assert res.exit_code == 0, res.output
    md = (tmp_path / "r" / "report.md").read_text()
    assert "| method | seeds | 0 | 100 | 150 | 200 | 300 |" in md
    row = next(ln for ln in md.splitlines() if ln.startswith("| reward | 1 | 0.000 [0.000, 0.000] |"))
    assert row.split(" | ")[3:6] == ["-", "0.300 [0.300, 0.300]", "-"]
    plain = compare(CompareConfig(runs=[str(runs)], out=str(tmp_path / "z"), reps=100, band_reps=50,
                                  plots=False))
    assert "points" not in plain["sections"]["rl"]["groups"]["rl"]["eval_win_rate"]


def test_figures_are_images_of_the_right_size(runs, tmp_path):
    pretrain_run(runs, "pre-a", 0)
    pretrain_run(runs, "pre-b", 0, drop=["message"])
    out = tmp_path / "report"
    rep = compare(CompareConfig(runs=[str(runs)], out=str(out), reps=100, band_reps=50))
    assert set(rep["sections"]) == {"rl", "pretrain"}
    assert set(rep["sections"]["pretrain"]["groups"]) == {"dynamics", "dynamics-no-message"}
    pre = rep["sections"]["pretrain"]["groups"]["dynamics"]
    assert pre["changed_acc"]["final"]["iqm"] == pytest.approx(0.3)
    assert pre["copy_acc"]["final"]["mean"] == 0.9
    for stem in ("eval_win_rate", "eval_return", "train_return", "cell_acc", "changed_acc"):
        with Image.open(out / f"{stem}.png") as im:
            im.verify()
        with Image.open(out / f"{stem}.png") as im:
            assert im.size == (640, 400) and im.format == "PNG"
            colours = np.unique(np.asarray(im.convert("RGB")).reshape(-1, 3), axis=0)
            assert len(colours) > 20  # lines, bands, text: not a blank canvas
        svg = (out / f"{stem}.svg").read_text()
        assert svg.lstrip().startswith("<?xml") and "<svg" in svg
    assert "![eval_win_rate](eval_win_rate.png)" in (out / "report.md").read_text()


def test_group_by_name_and_unaligned_schedules(tmp_path):
    rl_run(tmp_path, "rl", 0, 0.4, frames=(0, 100, 200))
    rl_run(tmp_path, "rl", 1, 0.8, frames=(0, 150, 300))
    (tmp_path / "rl-s1").rename(tmp_path / "other-s1")
    rep = compare(CompareConfig(runs=[str(tmp_path / "rl-s0"), str(tmp_path / "other-s1")],
                                out=str(tmp_path / "n"), group_by="name", reps=100, band_reps=50,
                                plots=False))
    assert set(rep["sections"]["rl"]["groups"]) == {"rl", "other"}
    rep = compare(CompareConfig(runs=[str(tmp_path / "rl-s0"), str(tmp_path / "other-s1")],
                                out=str(tmp_path / "m"), reps=100, band_reps=50, plots=False))
    m = rep["sections"]["rl"]["groups"]["rl"]["eval_win_rate"]
    # the shared frames 0 (both) and 0..200: run 1 interpolated at 100 and 200
    assert m["curve"]["x"] == [0.0, 100.0, 150.0, 200.0]
    assert m["final"]["values"] == pytest.approx([0.4, 0.4 + (200 - 150) / 150 * 0.4])


def test_runs_from_init_files_are_named_by_what_made_the_file(tmp_path, caplog, monkeypatch):
    """The baselines that are ``--method rl`` from a pretrained start (paper.py's vae and inverse)
    group apart from tabula-rasa rl, by the config.json of the run that wrote their --init file; a
    relative --init is found from a parent folder of the run (where it was started)."""
    made = tmp_path / "made"
    for name, cfg in (("vae", {"dataset": "d", "objective": "vae", "target": "symbols"}),
                      ("dyn", {"dataset": "d", "objective": "dynamics", "target": "symbols"}),
                      ("bc-idm", {"dataset": "d", "labels": "idm-s0", "min_confidence": 0.0}),
                      ("bc-true", {"dataset": "d", "labels": "", "min_confidence": 0.0})):
        (made / name).mkdir(parents=True)
        (made / name / "config.json").write_text(json.dumps({"config": cfg}))
        (made / name / ("agent.pt" if name.startswith("bc") else "teacher.pt")).write_bytes(b"")
    runs = tmp_path / "runs"
    inits = {("rl", 0): "", ("rl", 1): str(made / "vae" / "teacher.pt"), ("rl", 2): "made/bc-idm/agent.pt",
             ("rl", 3): str(made / "bc-true"), ("rl", 4): str(made / "dyn" / "teacher.pt"),
             ("ldd", 5): str(made / "vae" / "teacher.pt"), ("rl", 6): str(tmp_path / "gone" / "agent.pt"),
             ("rl", 7): "none"}
    for (method, seed), init in inits.items():
        run = rl_run(runs, method, seed, 0.5)
        cfg = json.loads((run / "config.json").read_text())
        cfg["config"]["init"] = init
        (run / "config.json").write_text(json.dumps(cfg))
    monkeypatch.chdir(runs)  # the relative --init is not under the working directory, but under a parent
    vae_pretrain = pretrain_run(tmp_path, "vae-pretrain", 0)
    cfg = json.loads((vae_pretrain / "config.json").read_text())
    cfg["config"]["objective"] = "vae"
    (vae_pretrain / "config.json").write_text(json.dumps(cfg))
    with caplog.at_level("WARNING", logger="ldd_train.analysis.curves"):
        rep = compare(CompareConfig(runs=[str(runs), str(vae_pretrain)], out=str(tmp_path / "r"), reps=100,
                                    band_reps=50, plots=False))
    groups = {g: s["eval_win_rate"]["seeds"] for g, s in rep["sections"]["rl"]["groups"].items()}
    assert groups == {"rl": [0, 7], "inverse": [2], "vae": [1], "bc": [3], "ldd+vae": [5],
                      "rl+dynamics-init": [4], "rl+init": [6]}
    assert list(groups)[:3] == ["rl", "inverse", "vae"]  # the paper's order first
    assert [r.message for r in caplog.records if "is not found" in r.message] == [
        f"{runs / 'rl-s6'}: its --init {tmp_path / 'gone' / 'agent.pt'} (or the config.json of the run that "
        "made it) is not found; counted as rl+init"]
    assert list(rep["sections"]["pretrain"]["groups"]) == ["vae"]


def test_cli_report_and_errors(runs, tmp_path):
    out = tmp_path / "r"
    res = CliRunner().invoke(main, ["compare", str(runs / "rl-s0"), str(runs / "ldd-s1"), "--out", str(out),
                                    "--reps", "100", "--band-reps", "50", "--no-plots"])
    assert res.exit_code == 0, res.output
    assert "final IQM: rl 0.100, ldd 0.700" in res.output
    assert (out / "report.md").is_file() and not (out / "eval_win_rate.svg").exists()
    (tmp_path / "empty").mkdir()
    for bad, why in ((tmp_path / "nope", "no such run directory"),
                     (tmp_path / "empty", "neither a run directory (config.json) nor a folder of runs")):
        res = CliRunner().invoke(main, ["compare", str(bad), "--out", str(out)])
        assert res.exit_code == 1 and "Traceback" not in res.output
        assert res.output.strip().splitlines()[-1] == f"Error: {bad}: {why}"
    (runs / "rl-s0" / "eval.csv").unlink()
    (runs / "rl-s0" / "metrics.csv").unlink()
    res = CliRunner().invoke(main, ["compare", str(runs / "rl-s0"), "--out", str(out)])
    assert res.exit_code == 1 and "no eval.csv or metrics.csv" in res.output
    res = CliRunner().invoke(main, ["compare", str(runs), "--out", str(out), "--group-by", "seed"])
    assert res.exit_code == 2
