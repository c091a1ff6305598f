"""`ldd-train compare`: runs grouped by method (seeds together) into learning-curve figures and one
table of final and area-under-curve scores, each an interquartile mean over seeds with a 95%
stratified-bootstrap interval (``aggregate``, by rliable). Writes into the report folder:

* ``report.md`` (the tables, the figures linked) and ``report.json`` (every number, per-seed values);
* ``<metric>.png`` and ``<metric>.svg`` per curve: for RL runs the held-out win rate and return and
  the training return against frames; for pretraining runs the held-out cell and changed-cell
  accuracy against optimiser steps, with copying the last frame as a dashed line.

Reading a run never changes it; each output file is written whole and renamed into place, so a
report folder holds either the last complete report's file or the new one.
"""
from __future__ import annotations

import json
import logging
from collections import defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..config import InputError, _help
from . import aggregate, curves, plots

log = logging.getLogger(__name__)
TABLE_METRICS = {"rl": ["eval_win_rate", "eval_return"], "pretrain": ["cell_acc", "changed_acc", "copy_acc"]}
FIGURES = {"rl": ["eval_win_rate", "eval_return", "train_return"], "pretrain": ["cell_acc", "changed_acc"]}


@dataclass
class CompareConfig:
    runs: list = _help("run directories (or folders of run directories) of ldd-train rl / pretrain",
                       default_factory=list)
    out: str = _help("report folder (created; report.md, report.json, one PNG and SVG per curve)",
                     default="report")
    group_by: str = _help("what puts runs together: method (the run's --method, or for a run started "
                          "from an --init file what made it: vae, inverse, bc; a pretraining run's "
                          "objective and dropped fields) | name (the folder name less a trailing -s<seed>)",
                          default="method", choices=("method", "name"))
    mode: str = _help("which held-out evaluation of RL runs: greedy | sampled", default="greedy",
                      choices=("greedy", "sampled"))
    reps: int = _help("bootstrap resamples of each interval", default=2000, low=100)
    band_reps: int = _help("bootstrap resamples of each point of a curve's shaded band", default=500, low=50)
    confidence: float = _help("coverage of the intervals", default=0.95, low=0, high=1, low_open=True,
                              high_open=True)
    seed: int = _help("seed of the bootstrap (the same runs give the same report)", default=0, low=0)
    points: int = _help("also tabulate each metric's IQM [CI] at this many evaluations spread evenly over "
                        "training, first to last (0: only the final and AUC columns)", default=0, low=0)
    plots: bool = _help("draw the figures (PNG + SVG); --no-plots writes the tables only", default=True)
    title: str = _help("heading of the report (default: the environments or datasets compared)", default="")


def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    tmp.replace(path)


def _group_runs(cfg: CompareConfig) -> dict[str, dict[str, list[curves.Run]]]:
    """``{kind: {group: [runs]}}``."""
    paths = curves.find_runs(cfg.runs)
    if not paths:
        raise InputError("no run directories given")
    out: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for p in paths:
        r = curves.read_run(p, cfg.group_by, cfg.mode)
        out[r.kind][r.group].append(r)
    for groups in out.values():
        for g, runs in groups.items():
            seeds = [r.seed for r in runs]
            if len(set(seeds)) < len(seeds):
                log.warning("%s: several runs share a seed (%s); each counts as one run", g, seeds)
    return out


def _grid(kind: str, metric: str, runs: list[curves.Run]):
    """(runs that have the metric, x, y [runs, n]) on their shared grid, or None."""
    have = [r for r in runs if metric in r.curves]
    if not have:
        return None
    grid = aggregate.on_common_grid([r.curves[metric] for r in have])
    if grid is None:
        log.warning("%s %s: the runs' curves share no range of %s; left out", have[0].group, metric,
                    curves.x_label(kind))
        return None
    return have, *grid


def spread(xs: list[float], n: int) -> list[float]:
    """``n`` of the sorted values ``xs`` spread evenly from the first to the last (fewer when there
    are fewer)."""
    if n <= 0 or not xs:
        return []
    if n == 1:
        return [xs[-1]]
    return sorted({xs[round(i * (len(xs) - 1) / (n - 1))] for i in range(n)})


def point_key(x: float) -> str:
    """A point's key in ``report.json`` (``"100000"``; a fraction as Python writes it)."""
    return f"{x:.0f}" if float(x).is_integer() else repr(float(x))


def _metric_summary(grid, at: list[float], cfg: CompareConfig) -> dict:
    have, x, y = grid
    final = aggregate.iqm_interval(aggregate.final_scores(y), cfg.reps, cfg.confidence, cfg.seed)
    auc = aggregate.iqm_interval(aggregate.auc_scores(x, y), cfg.reps, cfg.confidence, cfg.seed)
    iqm, low, high = aggregate.iqm_band(y, cfg.band_reps, cfg.confidence, cfg.seed)
    points = {}
    for a in at:  # only where every run of the group was evaluated (or interpolated): on its grid
        k = np.flatnonzero(x == a)
        if k.size:
            e = aggregate.iqm_interval(y[:, k[0]], cfg.reps, cfg.confidence, cfg.seed)
            points[point_key(a)] = {**e.as_dict(), "values": y[:, k[0]].tolist()}
    return {"seeds": [r.seed for r in have], "runs": [str(r.path) for r in have], "final_x": float(x[-1]),
            "final": {**final.as_dict(), "values": aggregate.final_scores(y).tolist()},
            "auc": {**auc.as_dict(), "values": aggregate.auc_scores(x, y).tolist()},
            **({"points": points} if at else {}),
            "curve": {"x": x.tolist(), "iqm": iqm.tolist(), "low": low.tolist(), "high": high.tolist()}}


def _figures(kind: str, summary: dict, out: Path, mode: str) -> list[str]:
    written = []
    for metric in FIGURES[kind]:
        series = {g: {**s[metric]["curve"], "runs": len(s[metric]["seeds"])}
                  for g, s in summary.items() if metric in s}
        if not series:
            continue
        ref = None
        if kind == "pretrain":  # copying the last frame: the line a dynamics model must beat
            copies = [s["copy_acc"]["curve"] for s in summary.values() if "copy_acc" in s]
            if copies:
                ref = {"x": copies[0]["x"], "y": copies[0]["iqm"], "label": "copying the last frame"}
        label = curves.label(kind, metric, mode)
        what = "cell accuracy" if metric == "cell_acc" else label
        paths = plots.curve_figure(series, label[:1].upper() + label[1:], curves.x_label(kind), what,
                                   out / metric, reference=ref if metric == "cell_acc" else None)
        written += [p.name for p in paths]
    return written


def _fmt(e: dict) -> str:
    return f"{e['iqm']:.3f} [{e['ci_low']:.3f}, {e['ci_high']:.3f}]"


def _markdown(report: dict) -> str:
    cfg = report["config"]
    L = [f"# {report['title']}", "",
         f"Interquartile mean over seeds, with {cfg['confidence']:.0%} stratified-bootstrap intervals "
         f"(rliable, {cfg['reps']} resamples, seed {cfg['seed']}). *final*: the value at the last "
         "evaluation all of a method's seeds reached; *AUC*: the area under the curve divided by its span "
         "(the curve's mean height: higher means it learned sooner).", ""]
    for kind, section in report["sections"].items():
        L.append("## RL runs" if kind == "rl" else "## Pretraining runs (held-out dynamics)")
        L.append("")
        for key, value in section["info"].items():
            L.append(f"- {key}: {value}")
        L.append("")
        for metric in TABLE_METRICS[kind]:
            rows = [(g, s[metric]) for g, s in section["groups"].items() if metric in s]
            if not rows:
                continue
            L += [f"### {section['labels'][metric]}", "",
                  "| method | seeds | final IQM [CI] | final mean | at | AUC IQM [CI] |",
                  "| --- | --- | --- | --- | --- | --- |"]
            for g, m in rows:
                name = plots.PAPER.get(g, g)
                method = f"{g} ({name})" if name != g else g
                L.append(f"| {method} | {len(m['seeds'])} | {_fmt(m['final'])} | {m['final']['mean']:.3f} | "
                         f"{m['final_x']:,.0f} | {_fmt(m['auc'])} |")
            L.append("")
            at = sorted({float(x) for _, m in rows for x in m.get("points", {})})  # keys are numbers
            if at:  # the same metric over training (--points)
                unit = "frames" if kind == "rl" else "steps"
                L += [f"Over training, IQM [CI] at each point ({unit}):", "",
                      "| method | seeds | " + " | ".join(f"{x:,.0f}" for x in at) + " |",
                      "| --- " * (len(at) + 2) + "|"]
                for g, m in rows:
                    have = m.get("points", {})
                    cells = [_fmt(have[point_key(x)]) if point_key(x) in have else "-" for x in at]
                    L.append(f"| {g} | {len(m['seeds'])} | " + " | ".join(cells) + " |")
                L.append("")
        for fig in section["figures"]:
            if fig.endswith(".png"):
                L += [f"![{fig[:-4]}]({fig})", ""]
    return "\n".join(L)


def compare(cfg: CompareConfig) -> dict:
    """Read the runs, write the report folder, return the report (what ``report.json`` holds)."""
    grouped = _group_runs(cfg)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    sections = {}
    for kind in ("rl", "pretrain"):
        if kind not in grouped:
            continue
        table = curves.RL_METRICS if kind == "rl" else curves.PRETRAIN_METRICS
        grids = {g: {m: grid for m in table for grid in [_grid(kind, m, grouped[kind][g])]
                     if grid is not None} for g in plots.ordered(grouped[kind])}
        # the points of the over-training table: spread over every evaluation any group has
        at = {m: spread(sorted({float(v) for gs in grids.values() if m in gs for v in gs[m][1]}), cfg.points)
              for m in table}
        summary = {g: {m: _metric_summary(grid, at[m], cfg) for m, grid in gs.items()}
                   for g, gs in grids.items()}
        infos = [r.info for runs in grouped[kind].values() for r in runs]
        keys = ("env", "algo") if kind == "rl" else ("dataset",)
        info = {k: ", ".join(sorted({str(i.get(k)) for i in infos})) for k in keys}
        sections[kind] = {"info": info, "groups": summary,
                          "labels": {m: curves.label(kind, m, cfg.mode) for m in table},
                          "figures": _figures(kind, summary, out, cfg.mode) if cfg.plots else []}
    title = cfg.title or "Comparison: " + "; ".join(v for s in sections.values() for v in s["info"].values())
    report = {"title": title, "config": asdict(cfg), "sections": sections}
    _write_text(out / "report.json", json.dumps(report, indent=1) + "\n")
    _write_text(out / "report.md", _markdown(report) + "\n")
    return report


def summary_line(report: dict, out: str) -> str:
    """One line for the terminal: the final held-out IQM of each method."""
    parts = []
    for kind, metric in (("rl", "eval_win_rate"), ("pretrain", "changed_acc")):
        for g, s in report["sections"].get(kind, {}).get("groups", {}).items():
            if metric in s:
                parts.append(f"{g} {s[metric]['final']['iqm']:.3f}")
    figures = sum(len(s["figures"]) for s in report["sections"].values())
    return f"{out}: report.md, report.json and {figures} figures; final IQM: {', '.join(parts) or '-'}"
