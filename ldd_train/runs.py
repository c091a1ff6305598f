"""A run directory: resolved config, checkpoints (``checkpoints/<step>/state.pt`` + ``last``), and
metrics (``metrics.csv`` and TensorBoard events under ``tb/``).

Checkpoints are written to a temporary directory and renamed into place, and ``last`` is a
symlink replaced atomically, so a run killed at any moment resumes from a whole checkpoint.
Resuming truncates ``metrics.csv`` to the checkpoint's step, so the file of a resumed run reads as
that of an uninterrupted one.
"""
from __future__ import annotations

import csv
import json
import os
import shutil
from pathlib import Path
from typing import Any

import torch

METRIC_COLUMNS = ["step", "split", "loss", "cell_acc", "changed_acc", "copy_acc", "cells", "changed",
                  "frames_per_s", "data_wait_frac", "elapsed_s"]


class RunDir:
    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.checkpoints = self.path / "checkpoints"

    # -- config
    def write_json(self, name: str, obj: Any) -> None:
        self.path.mkdir(parents=True, exist_ok=True)
        tmp = self.path / f".{name}.tmp"
        tmp.write_text(json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n")
        tmp.replace(self.path / name)

    def read_json(self, name: str) -> Any:
        return json.loads((self.path / name).read_text())

    # -- checkpoints
    def last_step(self) -> int | None:
        last = self.checkpoints / "last"
        if not (last / "state.pt").exists():
            return None
        return int(os.readlink(last))

    def save(self, step: int, state: dict, keep: int = 0) -> Path:
        self.checkpoints.mkdir(parents=True, exist_ok=True)
        final = self.checkpoints / str(step)
        tmp = self.checkpoints / f".tmp-{step}"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        torch.save(state, tmp / "state.pt")
        if final.exists():
            shutil.rmtree(final)
        tmp.rename(final)
        link = self.checkpoints / ".last.tmp"
        if link.is_symlink() or link.exists():
            link.unlink()
        link.symlink_to(str(step))
        link.replace(self.checkpoints / "last")
        if keep:
            steps = sorted(int(p.name) for p in self.checkpoints.iterdir() if p.name.isdigit())
            for s in steps[:-keep]:
                if s != step:
                    shutil.rmtree(self.checkpoints / str(s), ignore_errors=True)
        return final

    def load(self, step: int | None = None) -> dict:
        where = self.checkpoints / (str(step) if step is not None else "last") / "state.pt"
        return torch.load(where, map_location="cpu", weights_only=False)


class Metrics:
    """Rows to ``metrics.csv`` and scalars to TensorBoard (``<split>/<name>``)."""

    def __init__(self, run: RunDir, resume_step: int | None = None, tensorboard: bool = True):
        self.file = run.path / "metrics.csv"
        rows = []
        if resume_step is not None and self.file.exists():
            with open(self.file, newline="") as f:
                rows = [r for r in csv.DictReader(f) if int(r["step"]) <= resume_step]
        with open(self.file, "w", newline="") as f:
            w = csv.DictWriter(f, METRIC_COLUMNS)
            w.writeheader()
            w.writerows(rows)
        self.tb = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # tensorboard is a dependency; keep CSV going without it
                SummaryWriter = None
            if SummaryWriter is not None:
                purge = resume_step + 1 if resume_step is not None else None
                self.tb = SummaryWriter(log_dir=str(run.path / "tb"), purge_step=purge)

    def log(self, step: int, split: str, values: dict[str, float]) -> None:
        row = {"step": step, "split": split, **{k: values.get(k, "") for k in METRIC_COLUMNS[2:]}}
        with open(self.file, "a", newline="") as f:
            csv.DictWriter(f, METRIC_COLUMNS).writerow(row)
        if self.tb is not None:
            for k, v in values.items():
                if isinstance(v, (int, float)):
                    self.tb.add_scalar(f"{split}/{k}", v, step)

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


def read_metrics(path: str | Path) -> list[dict[str, Any]]:
    """metrics.csv as dicts with numbers converted."""
    with open(Path(path) / "metrics.csv" if Path(path).is_dir() else path, newline="") as f:
        rows = list(csv.DictReader(f))
    out = []
    for r in rows:
        out.append({k: (r[k] if k == "split" else (float(r[k]) if r[k] != "" else None)) for k in r})
    return out
