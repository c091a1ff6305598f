"""Learning curves read from run directories: what ``ldd-train rl`` and ``ldd-train pretrain`` wrote.

An RL run (``config.json`` with an ``algo``) has ``eval.csv`` (held-out evaluations: ``frames``,
``win_rate``, ``mean_return``, one row per mode, ``greedy`` and ``sampled``) and ``metrics.csv``
(training rows: ``frames``, ``return``, ``win_rate``). A pretraining run has ``metrics.csv`` whose
``eval`` rows hold the held-out dynamics accuracies (``cell_acc``, ``changed_acc``, ``copy_acc``)
against optimiser ``step``. Only csv and json are read here (no torch), so ``compare`` starts fast.
"""
from __future__ import annotations

import csv
import json
import logging
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import InputError

log = logging.getLogger(__name__)

#: metric -> (file, row split, column, x column, label), by kind of run; ``{mode}`` is greedy or sampled
RL_METRICS = {
    "eval_win_rate": ("eval.csv", "{mode}", "win_rate", "frames", "held-out win rate ({mode})"),
    "eval_return": ("eval.csv", "{mode}", "mean_return", "frames", "held-out return ({mode})"),
    "train_return": ("metrics.csv", "train", "return", "frames", "training return"),
}
PRETRAIN_METRICS = {
    "cell_acc": ("metrics.csv", "eval", "cell_acc", "step", "held-out cell accuracy"),
    "changed_acc": ("metrics.csv", "eval", "changed_acc", "step", "held-out changed-cell accuracy"),
    "copy_acc": ("metrics.csv", "eval", "copy_acc", "step", "copying the last frame (cell accuracy)"),
}
SEED_SUFFIX = re.compile(r"-s\d+$")


@dataclass
class Run:
    """One run directory's curves: ``curves[metric] = (x, y)`` as float arrays sorted by x."""
    path: Path
    kind: str                                  # "rl" | "pretrain"
    group: str                                 # the method (or name) the run is counted under
    seed: int
    curves: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    info: dict = field(default_factory=dict)   # env, algo, dataset: what the report names


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _number(v: str | None) -> float | None:
    try:
        x = float(v) if v not in (None, "") else None
    except ValueError:
        return None
    return x if x is not None and math.isfinite(x) else None


def _curve(rows: list[dict[str, str]], split: str, column: str, xcol: str):
    pts = {}
    for r in rows:
        if r.get("split") != split:
            continue
        x, y = _number(r.get(xcol)), _number(r.get(column))
        if x is not None and y is not None:
            pts[x] = y  # a resumed run's repeated row counts once, the last one
    if not pts:
        return None
    xs = np.array(sorted(pts), dtype=np.float64)
    return xs, np.array([pts[x] for x in xs], dtype=np.float64)


def pretrain_method(cfg: dict) -> str:
    """The name of a pretraining run's variant: ``dynamics`` or ``dynamics-no-<dropped fields>``
    (the language ablations drop fields from the model's input); ``vae`` for ``--objective vae``
    (its accuracies are of reconstruction, not of the next step)."""
    drop = [d for d in cfg.get("drop") or [] if d]
    base = "vae" if cfg.get("objective") == "vae" else "dynamics"
    return base + (f"-no-{','.join(drop)}" if drop else "")


def _init_file(init: str, run: Path) -> Path | None:
    """Where an RL run's ``--init PATH`` is now: the path itself when absolute, else relative to this
    directory or to one of the run's parent folders (the folder the run was started from, when its
    ``--out`` was relative)."""
    given = Path(init)
    if given.is_absolute():
        return given if given.exists() else None
    for base in (Path.cwd(), *run.resolve().parents):
        if (base / given).exists():
            return base / given
    return None


def init_origin(init: str, run: Path) -> str | None:
    """What an ``--init`` file was made by, from the ``config.json`` of the run that wrote it: ``vae``
    (``pretrain --objective vae``), ``inverse`` (``bc --labels``: a clone of pseudo-labelled
    demonstrations), ``bc`` (a clone of logged actions), ``dynamics`` (a dynamics teacher); None when
    the file or its run's config is not found."""
    found = _init_file(init, run)
    if found is None:
        return None
    folder = found if found.is_dir() else found.parent
    try:
        cfg = json.loads((folder / "config.json").read_text())["config"]
    except (OSError, json.JSONDecodeError, KeyError, TypeError):
        return None
    if "labels" in cfg and "min_confidence" in cfg:  # ldd-train bc
        return "inverse" if cfg.get("labels") else "bc"
    if "objective" in cfg or "target" in cfg:  # ldd-train pretrain
        return "vae" if cfg.get("objective") == "vae" else "dynamics"
    return None


def rl_method(cfg: dict, run: Path) -> str:
    """The method an RL run is counted under: its ``--method``, except for a run started from an
    ``--init`` file, which is named by what made that file, so the paper's baselines that are
    ``--method rl`` from a pretrained start group apart from tabula-rasa RL: ``vae`` (from a VAE
    teacher), ``inverse`` (from a clone of inverse-dynamics labels), ``bc``, ``rl+dynamics-init``;
    another method from a file is ``<method>+<origin>``; an ``--init`` file that is not found any
    more, ``<method>+init`` (with a warning)."""
    method, init = cfg["method"], cfg.get("init") or ""
    if init in ("", "teacher", "none"):
        return method
    origin = init_origin(init, run)
    if origin is None:
        log.warning("%s: its --init %s (or the config.json of the run that made it) is not found; "
                    "counted as %s+init", run, init, method)
        return f"{method}+init"
    if origin == "dynamics":
        return f"{method}+dynamics-init"
    return origin if method == "rl" else f"{method}+{origin}"


def read_run(path: str | Path, group_by: str = "method", mode: str = "greedy") -> Run:
    """Read one run directory; :class:`InputError` naming the folder when it is not one."""
    p = Path(path)
    cfg_file = p / "config.json"
    if not cfg_file.is_file():
        raise InputError(f"{p}: no config.json (not a run directory of ldd-train rl or pretrain)")
    try:
        saved = json.loads(cfg_file.read_text())
        cfg = saved["config"]
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise InputError(f"{cfg_file}: not a run's config ({e})") from None
    kind = "rl" if "algo" in cfg and "method" in cfg else "pretrain"
    table = RL_METRICS if kind == "rl" else PRETRAIN_METRICS
    files: dict[str, list] = {}
    for name in {spec[0] for spec in table.values()}:
        if (p / name).is_file():
            files[name] = _rows(p / name)
    if not files:
        want = "eval.csv or metrics.csv" if kind == "rl" else "metrics.csv"
        raise InputError(f"{p}: no {want} (the run has not logged anything yet)")
    if group_by == "method":
        group = rl_method(cfg, p) if kind == "rl" else pretrain_method(cfg)
    else:  # the folder's name, less a trailing -s<seed>
        group = SEED_SUFFIX.sub("", p.name)
    info = ({"env": cfg.get("env"), "algo": cfg.get("algo"), "frames": cfg.get("frames")} if kind == "rl"
            else {"dataset": cfg.get("dataset"), "steps": cfg.get("steps"), "drop": cfg.get("drop") or []})
    run = Run(p, kind, group, int(cfg.get("seed", 0)), info=info)
    for metric, (file, split, column, xcol, _) in table.items():
        if file in files:
            c = _curve(files[file], split.format(mode=mode), column, xcol)
            if c is not None:
                run.curves[metric] = c
    if not run.curves:
        raise InputError(f"{p}: {', '.join(sorted(files))} hold no evaluation rows yet")
    return run


def find_runs(paths: list[str]) -> list[Path]:
    """Run directories named, or the run directories directly inside a folder that is not one
    (``compare runs/rl-messenger`` reads every ``<method>-s<seed>`` run there)."""
    out: list[Path] = []
    for s in paths:
        p = Path(s)
        if not p.exists():
            raise InputError(f"{p}: no such run directory")
        if (p / "config.json").is_file() or not p.is_dir():
            out.append(p)
            continue
        inner = sorted(q for q in p.iterdir() if (q / "config.json").is_file())
        if not inner:
            raise InputError(f"{p}: neither a run directory (config.json) nor a folder of runs")
        out += inner
    return out


def label(kind: str, metric: str, mode: str = "greedy") -> str:
    table = RL_METRICS if kind == "rl" else PRETRAIN_METRICS
    return table[metric][4].format(mode=mode)


def x_label(kind: str) -> str:
    return "frames" if kind == "rl" else "optimiser steps"
