"""The pictures in ``docs/gallery/``, made by the toolkit's own commands (never by hand):

* ``nethack.png``: a NetHack screen as the terminal showed it (a recorded game, ingested from its
  ttyrec: the real decoder path), with its caption;
* ``rtfm.png``, ``messenger.png`` and ``messenger.gif``: grid games from expert rollouts, cells
  coloured by entity with a legend, the manual and task as caption;
* ``stats.png``: ``ldd-data stats --plot`` of the RTFM demonstrations;
* ``learning-curve.png`` (training return) and ``heldout-win-rate.png``: ``ldd-train compare`` over a
  folder of RL runs (``--runs``), or, without it, over the runs of ``pipelines/paper.py --budget
  smoke`` made here (flat curves: 64 frames).

    python pipelines/gallery.py [--runs runs/rl-messenger] [--work /tmp/ldd-gallery] [--out docs/gallery]

Everything intermediate goes to ``--work``; a rerun reuses what is there (each command resumes).
"""
from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def sh(*args) -> None:
    cmd = [sys.executable, "-m", *map(str, args)]
    print("  $", " ".join(cmd[2:]), flush=True)
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)


def data(*args) -> None:
    sh("ldd_envs.commands", *args)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", default="", help="folder of RL runs for the learning curve (default: a smoke "
                    "pipeline run made here)")
    ap.add_argument("--work", default="/tmp/ldd-gallery", help="where the datasets and runs are made")
    ap.add_argument("--out", default=str(ROOT / "docs" / "gallery"), help="where the pictures go")
    a = ap.parse_args()
    work, out = Path(a.work), Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    work.mkdir(parents=True, exist_ok=True)

    print("NetHack: one recorded game (walk policy, 80 steps), ingested from its ttyrec")
    if not (work / "nh-rec").exists():
        data("record", "nethack", "--episodes", 1, "--max-steps", 80, "--policy", "walk", "--seed", 0,
             "--out", work / "nh-rec")
    data("ingest", "ttyrec", work / "nh-rec", "--out", work / "nethack")
    data("render", work / "nethack", "--episode", 0, "--steps", 60, "--out", out / "nethack.png")

    print("RTFM and Messenger: expert rollouts")
    data("ingest", "rollouts", "--env", "rtfm-s1-v0", "--episodes", 40, "--seed", 0, "--out", work / "rtfm")
    data("render", work / "rtfm", "--episode", 0, "--out", out / "rtfm.png")
    data("ingest", "rollouts", "--env", "messenger-stage1", "--episodes", 40, "--seed", 0,
         "--out", work / "messenger")
    data("render", work / "messenger", "--episode", 1, "--out", out / "messenger.png")
    data("render", work / "messenger", "--episode", 1, "--steps", "0:", "--fps", 2,
         "--out", out / "messenger.gif")
    data("stats", work / "rtfm", "--plot", out / "stats.png")

    print("learning curve")
    runs = Path(a.runs) if a.runs else work / "paper" / "rl"
    if not a.runs:
        subprocess.run([sys.executable, str(ROOT / "pipelines" / "paper.py"), "--env", "messenger-stage1",
                        "--methods", "rl,ldd", "--seeds", "1", "--budget", "smoke",
                        "--out", str(work / "paper")],
                       check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    sh("ldd_train.cli", "compare", runs, "--out", work / "report")
    shutil.copyfile(work / "report" / "train_return.png", out / "learning-curve.png")
    shutil.copyfile(work / "report" / "eval_win_rate.png", out / "heldout-win-rate.png")
    for p in sorted(out.iterdir()):
        print(f"{p}: {p.stat().st_size / 1024:.0f} KiB")


if __name__ == "__main__":
    main()
