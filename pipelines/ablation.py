"""The paper's language ablations as one pipeline: the dynamics model trained with and without its
language fields (the same data, steps and seeds), scored on held-out episodes, one table.

    python pipelines/ablation.py --env nethack [--games 12] [--max-steps 1000] [--seeds 0,1,2] [--steps N]
    python pipelines/ablation.py --env touchdown --routes DIR|FILE... --segmentation MAPS.npz [--graph DIR]
    python pipelines/ablation.py --env nethack --table RUNS_DIR     # only the table of finished runs
    ... [--runs DIR] [--data-only] [-- MORE ldd-train pretrain OPTIONS]

* ``nethack``: ``full`` against ``no-msg`` (``--drop message``) and ``no-msg,stats`` (``--drop
  message,status``) on games recorded with NLE (``ldd-data record nethack`` -> ``ingest ttyrec``),
  held out: a seeded 10% of the games (the dataset has one split). Columns: cell, map-row,
  message-row, status-row and changed-cell accuracy, each beside copying the last frame.
* ``touchdown``: ``full`` against ``no-desc`` (``--drop caption``: the templated description of the
  view), predicting the next segmentation window (``--target segmentation``) on the user's routes
  (``ldd-data ingest touchdown`` of ``train.json`` and ``dev.json`` with the segmentation maps),
  held out: the ``dev`` routes. Needs the maps (``maj_ds_a10.npz``, not public: docs/touchdown.md).

Each row is the mean and standard deviation over seeds of each run's last held-out evaluation
(``result.json``; not the selected teacher's: selection on the same episodes would flatter it). Every
stage is skipped when its output is complete (a recording marked done, a dataset with a manifest, a
run with ``result.json``; a started run continues with ``--resume``). Prints a Markdown table; the
last line is one JSON object. Run folders: ``RUNS/<condition>-seed<N>`` (``full``, ``no-message``,
``no-message-status``, ``no-caption``), as ``pipelines/nethack-ablation.sh`` always named them.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from paper import ldd_data, ldd_train, resume, run  # noqa: E402  (the same stage runner as paper.py)

from ldd_train.registry import data_root  # noqa: E402  (where ldd-train looks for registry datasets)

REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Ablation:
    name: str                          # the JSON line's "ablation"
    conditions: dict[str, str]         # row name -> --drop fields ("" for the full model)
    columns: list[tuple[str, str]]     # result.json eval key -> column heading


ABLATIONS = {
    "nethack": Ablation("nethack-language",
                        {"full": "", "no-msg": "message", "no-msg,stats": "message,status"},
                        [("cell_acc", "cells"), ("copy_acc", "copy"), ("map_acc", "map rows"),
                         ("map_copy_acc", "map copy"), ("map_changed_acc", "map changed"),
                         ("changed_acc", "changed cells"), ("message_acc", "message row"),
                         ("status_acc", "status rows")]),
    "touchdown": Ablation("touchdown-language", {"full": "", "no-desc": "caption"},
                          [("cell_acc", "cells"), ("copy_acc", "copy"), ("changed_acc", "changed cells"),
                           ("kept_acc", "kept cells")]),
}


def run_name(drop: str) -> str:
    """The folder prefix of a condition: ``full``, ``no-message``, ``no-message-status``, ``no-caption``."""
    return "no-" + drop.replace(",", "-") if drop else "full"


def table(runs: Path, env: str = "nethack") -> dict:
    """``{condition: {"seeds", <column>: {"mean", "sd"}, "steps", "frames_per_s", "held_out"}}`` of the
    finished runs under ``runs``."""
    out = {}
    for name, drop in ABLATIONS[env].conditions.items():
        done = [r for r in sorted(runs.glob(f"{run_name(drop)}-seed*")) if (r / "result.json").is_file()]
        if not done:
            continue
        results = [json.loads((r / "result.json").read_text()) for r in done]
        row = {"seeds": len(done)}
        for key, _ in ABLATIONS[env].columns:
            vals = [res["eval"][key] for res in results if key in res["eval"]]
            if vals:
                sd = statistics.stdev(vals) if len(vals) > 1 else 0.0
                row[key] = {"mean": statistics.fmean(vals), "sd": sd}
        config = json.loads((done[-1] / "config.json").read_text())
        row["steps"] = config["config"]["steps"]
        row["frames_per_s"] = statistics.fmean(res.get("frames_per_s", 0.0) or 0.0 for res in results)
        if "dataset" in config:
            row["held_out"] = config["dataset"].get("eval")
        out[name] = row
    return out


def print_table(rows: dict, env: str) -> None:
    columns = ABLATIONS[env].columns
    print("| model | seeds | " + " | ".join(label for _, label in columns) + " |")
    print("|---|---|" + "---|" * len(columns))
    for name, row in rows.items():
        cells = [f"{row[k]['mean']:.4f} ± {row[k]['sd']:.4f}" if k in row else "-" for k, _ in columns]
        print(f"| {name} | {row['seeds']} | " + " | ".join(cells) + " |")
    print(json.dumps({"ablation": ABLATIONS[env].name, "rows": rows}))


def nethack_data(a: argparse.Namespace, logs: Path) -> Path:
    rec = data_root() / "recordings" / f"nethack-ablation-{a.games}"
    ds = Path(a.dataset) if a.dataset else data_root() / f"nethack-ablation-{a.games}"
    if (ds / "manifest.json").is_file():   # made already: its recordings are not needed again
        return ds
    if not (rec / ".done").is_file():
        print(f"recording {a.games} NetHack games ({a.max_steps} steps at most)", flush=True)
        run(ldd_data("record", "nethack", "--episodes", a.games, "--max-steps", a.max_steps, "--out", rec),
            logs / "record.log")
        (rec / ".done").touch()
    run(ldd_data("ingest", "ttyrec", rec, "--out", ds), logs / "ingest.log")
    return ds


def _given(value, variable: str) -> str:
    return value or os.environ.get(variable, "")


def touchdown_inputs(a: argparse.Namespace) -> tuple[list[Path], Path, Path]:
    """(route files, graph folder, segmentation maps), or SystemExit naming what is missing."""
    seg = _given(a.segmentation, "TOUCHDOWN_SEGMENTATION")
    if not seg:
        raise SystemExit("ablation.py --env touchdown: no segmentation maps: give --segmentation PATH (or "
                         "set TOUCHDOWN_SEGMENTATION) to maj_ds_a10.npz, SILG's SymTouchdown maps, which the "
                         "model predicts; they are handed out on request (docs/touchdown.md)")
    if not Path(seg).is_file():
        raise SystemExit(f"ablation.py --env touchdown: --segmentation {seg}: no such file (the segmentation "
                         "maps, maj_ds_a10.npz)")
    given = a.routes or ([os.environ["TOUCHDOWN_ROUTES"]] if os.environ.get("TOUCHDOWN_ROUTES") else [])
    if not given:
        raise SystemExit("ablation.py --env touchdown: no routes: give --routes DIR (holding train.json and "
                         "dev.json of the Touchdown repository) or the files")
    routes: list[Path] = []
    for r in map(Path, given):
        if r.is_dir():
            found = [r / f"{s}.json" for s in ("train", "dev") if (r / f"{s}.json").is_file()]
            if not found:
                raise SystemExit(f"ablation.py --env touchdown: --routes {r}: no train.json or dev.json "
                                 "there")
            routes += found
        elif r.is_file():
            routes.append(r)
        else:
            raise SystemExit(f"ablation.py --env touchdown: --routes {r}: no such file or folder")
    graph = Path(_given(a.graph, "TOUCHDOWN_GRAPH") or REPO.parent / "shared" / "data" / "touchdown")
    if not (graph / "nodes.txt").is_file() or not (graph / "links.txt").is_file():
        raise SystemExit(f"ablation.py --env touchdown: --graph {graph}: no nodes.txt and links.txt there "
                         "(the street graph of the Touchdown repository)")
    return routes, graph, Path(seg)


def touchdown_data(a: argparse.Namespace, logs: Path) -> Path:
    ds = Path(a.dataset) if a.dataset else data_root() / "touchdown-ablation"
    if (ds / "manifest.json").is_file():   # made already: the maps, routes and graph are not needed again
        return ds
    routes, graph, seg = touchdown_inputs(a)
    print(f"ingesting {len(routes)} route file(s) with their segmentation views", flush=True)
    run(ldd_data("ingest", "touchdown", *routes, "--graph", graph, "--segmentation", seg, "--out", ds),
        logs / "ingest.log")
    return ds


def ablation(a: argparse.Namespace, extra: list[str]) -> dict:
    runs = Path(a.runs or f"runs/{a.env}-ablation")
    logs = runs / "logs"
    ds = nethack_data(a, logs) if a.env == "nethack" else touchdown_data(a, logs)
    if a.data_only:
        print(f"dataset made: {ds} (--data-only: no training)")
        return {}
    target = ["--target", "segmentation"] if a.env == "touchdown" else []
    for seed in a.seeds:
        for name, drop in ABLATIONS[a.env].conditions.items():
            d = runs / f"{run_name(drop)}-seed{seed}"
            if (d / "result.json").is_file():
                continue
            print(f"{name}, seed {seed}: pretraining{f' without {drop}' if drop else ''}", flush=True)
            run(ldd_train("pretrain", "--dataset", ds, "--out", d, "--seed", seed, *target,
                          *(["--steps", a.steps] if a.steps else []), "--no-progress",
                          *(["--drop", drop] if drop else []), *extra,
                          *resume(d)), logs / f"{d.name}.log")
    rows = table(runs, a.env)
    print_table(rows, a.env)
    return rows


def parse_args(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    """The options, and what follows ``--`` (more ``ldd-train pretrain`` options)."""
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", choices=sorted(ABLATIONS), required=True)
    ap.add_argument("--table", metavar="RUNS_DIR", help="print the table of the runs there and stop")
    ap.add_argument("--runs", help="folder of the runs (default runs/<env>-ablation)")
    ap.add_argument("--seeds", default="0,1,2", help="comma-separated seeds (default: %(default)s)")
    ap.add_argument("--steps", type=int, help="pretraining steps (default: ldd-train pretrain's)")
    ap.add_argument("--dataset", help="dataset folder (default: under LDD_DATA_ROOT, else data/)")
    ap.add_argument("--data-only", action="store_true", help="make the dataset and stop")
    ap.add_argument("--games", type=int, default=12, help="nethack: games recorded with NLE (default 12)")
    ap.add_argument("--max-steps", type=int, default=1000,
                    help="nethack: steps per game at most (default 1000)")
    ap.add_argument("--routes", nargs="+", help="touchdown: a folder of train.json / dev.json, or route "
                    "files (default $TOUCHDOWN_ROUTES)")
    ap.add_argument("--graph", help="touchdown: the street graph's folder (default $TOUCHDOWN_GRAPH, else "
                    "../shared/data/touchdown)")
    ap.add_argument("--segmentation", help="touchdown: the segmentation maps maj_ds_a10.npz (default "
                    "$TOUCHDOWN_SEGMENTATION)")
    a = ap.parse_args(argv)
    try:
        a.seeds = [int(s) for s in a.seeds.replace(" ", ",").split(",") if s]
    except ValueError:
        ap.error(f"--seeds {a.seeds!r}: comma-separated integers")
    return a, extra


def main(argv: list[str] | None = None) -> None:
    a, extra = parse_args(sys.argv[1:] if argv is None else argv)
    if a.table:
        if not Path(a.table).is_dir():
            raise SystemExit(f"ablation.py: --table {a.table}: no such folder of runs")
        print_table(table(Path(a.table), a.env), a.env)
        return
    ablation(a, extra)


if __name__ == "__main__":
    main()
