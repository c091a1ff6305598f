"""The held-out win-rate table of an RL comparison: runs named ``<method>-s<seed>`` under one
directory (as ``pipelines/rl-messenger.sh`` writes them), greedy win rate from each run's
``eval.csv`` at ``--points`` evaluations spread over training, mean +- standard deviation over
seeds, plus the mean over all evaluations (area under the learning curve: "learns faster").

    python pipelines/rl_table.py RUNS/rl-messenger [--points 3] [--mode greedy]
"""
from __future__ import annotations

import argparse
import csv
import re
import statistics
from collections import defaultdict
from pathlib import Path

ORDER = ["rl", "ldd", "ldd-no-init", "ldd-no-distill", "reward"]
PAPER = {"rl": "RL", "ldd": "LDD", "ldd-no-init": "LDD-init", "ldd-no-distill": "LDD-distill",
         "reward": "reward"}


def curve(run: Path, mode: str) -> list[tuple[int, float]]:
    with open(run / "eval.csv", newline="") as f:
        return [(int(float(r["frames"])),
                 float(r["win_rate"])) for r in csv.DictReader(f) if r["split"] == mode]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("root")
    ap.add_argument("--points", type=int, default=3)
    ap.add_argument("--mode", default="greedy")
    a = ap.parse_args()
    curves: dict[str, list] = defaultdict(list)
    for run in sorted(Path(a.root).iterdir()):
        m = re.fullmatch(r"(.+)-s(\d+)", run.name)
        if m and (run / "eval.csv").exists():
            c = curve(run, a.mode)
            if c:
                curves[m.group(1)].append(c)
    if not curves:
        raise SystemExit(f"{a.root}: no runs with eval.csv")
    frames = sorted({f for cs in curves.values() for c in cs for f, _ in c})
    picks = [frames[round(i * (len(frames) - 1) / max(a.points - 1, 1))] for i in range(a.points)]
    head = " | ".join(f"{p:,} frames" for p in picks)
    print(f"| method (paper) | seeds | {head} | mean over training |")
    print("| --- " * (a.points + 3) + "|")
    for method in sorted(curves, key=lambda m: ORDER.index(m) if m in ORDER else 99):
        cells = []
        for p in picks:
            vals = [dict(c)[p] for c in curves[method] if p in dict(c)]
            cells.append(f"{statistics.mean(vals):.3f} +- {statistics.pstdev(vals):.3f}" if vals else "-")
        auc = [statistics.mean(w for _, w in c) for c in curves[method]]
        print(f"| {method} ({PAPER.get(method, method)}) | {len(curves[method])} | " + " | ".join(cells)
              + f" | {statistics.mean(auc):.3f} +- {statistics.pstdev(auc):.3f} |")


if __name__ == "__main__":
    main()
