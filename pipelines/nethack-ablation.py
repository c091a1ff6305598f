"""The held-out table of the NetHack language ablation (pipelines/nethack-ablation.sh): one row per
condition (full, no-msg, no-msg,stats), mean and standard deviation over seeds of the last held-out
evaluation of each run (not the selected teacher's: selection on the same games would flatter it).
The same as ``python pipelines/ablation.py --env nethack --table RUNS_DIR`` (the pipeline of both
language ablations, NetHack and Touchdown, is pipelines/ablation.py).

    python pipelines/nethack-ablation.py RUNS_DIR

Prints a Markdown table; last line: one JSON object.
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ablation import print_table, table  # noqa: E402


def main():
    if len(sys.argv) != 2 or not Path(sys.argv[1]).is_dir():
        sys.exit("usage: python pipelines/nethack-ablation.py RUNS_DIR (the runs of nethack-ablation.sh)")
    print_table(table(Path(sys.argv[1]), "nethack"), "nethack")


if __name__ == "__main__":
    main()
