"""The held-out table of the NetHack language ablation (pipelines/nethack-ablation.sh): one row per
condition (full, no-msg, no-msg,stats), mean and standard deviation over seeds of the last held-out
evaluation of each run (not the selected teacher's: selection on the same games would flatter it).

    python pipelines/nethack-ablation.py RUNS_DIR

Prints a Markdown table; last line: one JSON object.
"""
from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

CONDITIONS = {"full": "full", "no-message": "no-msg", "no-message-status": "no-msg,stats"}
COLUMNS = [("cell_acc", "cells"), ("copy_acc", "copy"), ("map_acc", "map rows"),
           ("map_copy_acc", "map copy"), ("map_changed_acc", "map changed"), ("changed_acc", "changed cells"),
           ("message_acc", "message row"), ("status_acc", "status rows")]


def table(runs: Path) -> dict:
    out = {}
    for prefix, name in CONDITIONS.items():
        evals = []
        for run in sorted(runs.glob(f"{prefix}-seed*")):
            if (run / "result.json").is_file():
                evals.append(json.loads((run / "result.json").read_text())["eval"])
        if not evals:
            continue
        row = {"seeds": len(evals)}
        for key, _ in COLUMNS:
            vals = [e[key] for e in evals if key in e]
            sd = statistics.stdev(vals) if len(vals) > 1 else 0.0
            row[key] = {"mean": statistics.fmean(vals), "sd": sd}
        config = json.loads((run / "config.json").read_text())
        row["steps"] = config["config"]["steps"]
        row["frames_per_s"] = statistics.fmean(
            json.loads((r / "result.json").read_text()).get("frames_per_s", 0.0) or 0.0
            for r in sorted(runs.glob(f"{prefix}-seed*")) if (r / "result.json").is_file())
        out[name] = row
    return out


def main():
    if len(sys.argv) != 2 or not Path(sys.argv[1]).is_dir():
        sys.exit("usage: python pipelines/nethack-ablation.py RUNS_DIR (the runs of nethack-ablation.sh)")
    rows = table(Path(sys.argv[1]))
    print("| model | seeds | " + " | ".join(label for _, label in COLUMNS) + " |")
    print("|---|---|" + "---|" * len(COLUMNS))
    for name, row in rows.items():
        cells = [f"{row[k]['mean']:.4f} ± {row[k]['sd']:.4f}" for k, _ in COLUMNS]
        print(f"| {name} | {row['seeds']} | " + " | ".join(cells) + " |")
    print(json.dumps({"ablation": "nethack-language", "rows": rows}))


if __name__ == "__main__":
    main()
