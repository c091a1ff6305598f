"""A run directory: resolved config, checkpoints (``checkpoints/<step>/state.pt`` + ``last``), and
metrics (``metrics.csv`` and TensorBoard events under ``tb/``).

Checkpoints are written to a temporary directory and renamed into place, and ``last`` is a
symlink replaced atomically, so a run killed at any moment resumes from a whole checkpoint.
Resuming truncates ``metrics.csv`` to the checkpoint's step, so the file of a resumed run reads as
that of an uninterrupted one.

Every file here holds plain data only (tensors, numbers, strings, lists, dicts) and is read with
``torch.load(weights_only=True)`` (:func:`load_plain`): a crafted checkpoint or teacher file is refused,
never run. So RNG states are stored as tensors and lists (:func:`rng_state`), not as the numpy and
Python objects their libraries return.
"""
from __future__ import annotations

import csv
import json
import logging
import os
import pickletools
import random
import re
import shutil
import warnings
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .config import ConfigError

log = logging.getLogger(__name__)


class UnsafeFileError(ValueError):
    """A checkpoint or model file that is not plain data (it would run code, or it is damaged)."""


def load_plain(path: str | Path, map_location: Any = "cpu", what: str = "checkpoint") -> Any:
    """``torch.load(path, weights_only=True)`` with a one-line error naming the file: a pickle that
    names any class or function outside torch's plain-data set is refused before anything in it runs."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not a file" if path.exists() else f"{path}: no such {what} file")
    try:
        with warnings.catch_warnings():  # torch warns about pickle protocols before refusing
            warnings.simplefilter("ignore")
            return torch.load(path, map_location=map_location, weights_only=True)
    except OSError:
        raise
    except Exception as e:  # noqa: BLE001 (torch raises UnpicklingError, RuntimeError, KeyError... here)
        # torch names the global it refused; where it stops earlier (an opcode it does not know), the
        # globals are read from the pickle itself
        full = pickled_globals(path)
        refused = re.findall(r"GLOBAL ([\w.]+)", str(e))  # torch may leave out the module: complete it
        named = [next((g for g in full if g == n or g.endswith("." + n)), n) for n in refused] or full
        if named:
            why = f"it holds pickled objects ({', '.join(named[:3])}), which ldd never loads"
        else:
            lines = [line.strip() for line in str(e).splitlines() if line.strip()]
            detail = next((x for x in lines if "Unsupported" in x), lines[-1] if lines else "")[:160]
            why = f"not a plain-data torch file ({type(e).__name__}{': ' + detail if detail else ''})"
        raise UnsafeFileError(f"{path}: refused to load this {what}: {why}") from None


def pickled_globals(path: Path) -> list[str]:
    """The ``module.name`` globals a pickle (a torch zip's ``data.pkl`` or a bare pickle) would import,
    read with ``pickletools`` (which parses, never runs); [] when it holds none or cannot be parsed."""
    try:
        if zipfile.is_zipfile(path):
            with zipfile.ZipFile(path) as z:
                name = next((n for n in z.namelist() if n.endswith("data.pkl")), None)
                data = z.read(name) if name else b""
        else:
            data = path.read_bytes()
        found, strings = [], []
        for op, arg, _ in pickletools.genops(data):
            if op.name == "GLOBAL":
                found.append(str(arg).replace(" ", ".").replace("__builtin__.", "builtins."))
            elif op.name == "STACK_GLOBAL" and len(strings) >= 2:
                found.append(f"{strings[-2]}.{strings[-1]}")
            elif isinstance(arg, str):
                strings.append(arg)
        return [g for g in dict.fromkeys(found) if not g.startswith(("torch.", "collections.OrderedDict"))]
    except Exception:  # noqa: BLE001 (only for the message: a damaged file says so without it)
        return []


def rng_state() -> dict:
    """This process's torch, numpy and Python RNG states as tensors and lists (plain data)."""
    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    version, internal, gauss_next = random.getstate()
    return {"torch": torch.get_rng_state(),
            "numpy": {"kind": kind, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                      "has_gauss": int(has_gauss), "cached_gaussian": float(gauss)},
            "python": {"version": version, "internal": list(internal), "gauss_next": gauss_next}}


def set_rng_state(s: dict) -> None:
    """Restore what :func:`rng_state` returned."""
    torch.set_rng_state(s["torch"])
    n = s["numpy"]
    np.random.set_state((n["kind"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"],
                         n["cached_gaussian"]))
    p = s["python"]
    random.setstate((p["version"], tuple(p["internal"]), p["gauss_next"]))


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

    def resume_step(self, resume: bool) -> int | None:
        """The checkpoint a run continues from (None: it starts fresh). A run already here is never
        started over: without ``resume`` that is a :class:`ConfigError`."""
        step = self.last_step()
        if step is not None and not resume:
            raise ConfigError(f"{self.path} already holds a run (checkpoint {step}); pass --resume to "
                              f"continue it or choose another --out")
        return step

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
        """A checkpoint's state (plain data; :func:`load_plain` refuses anything else)."""
        where = self.checkpoints / (str(step) if step is not None else "last") / "state.pt"
        state = load_plain(where)
        if not isinstance(state, dict):
            raise UnsafeFileError(f"{where}: not an ldd checkpoint (a {type(state).__name__}, not a dict)")
        return state


class Metrics:
    """Rows to a CSV file of the run (``metrics.csv`` by default) and scalars to TensorBoard
    (``<split>/<name>``, events under ``tb/``).

    The file's columns are ``step``, ``split`` and then ``columns`` in their order; a logged value
    not among them goes to TensorBoard only, a column without a value is left empty. ``split`` names
    the group of a row (``train`` / ``eval`` for pretraining; an RL loop may use e.g. ``losses`` /
    ``charts``). ``resume_step``: keep the rows up to that step of an existing file and drop the
    rest (and TensorBoard events after it), so a resumed run's file reads as an uninterrupted one;
    None starts the file afresh. Resumed columns other than the file's are a ValueError, except with
    ``fewer_ok`` where the file has some of ``columns`` (an earlier version's): it keeps its own."""

    def __init__(self, run: RunDir, columns: Sequence[str], resume_step: int | None = None,
                 tensorboard: bool = True, file: str = "metrics.csv", fewer_ok: bool = False):
        self.columns = ["step", "split", *(c for c in columns if c not in ("step", "split"))]
        self.file = run.path / file
        rows = []
        if resume_step is not None and self.file.exists():
            with open(self.file, newline="") as f:
                reader = csv.DictReader(f)
                have = list(reader.fieldnames or [])
                if fewer_ok and have[:2] == self.columns[:2] and set(have) <= set(self.columns):
                    self.columns = have
                if reader.fieldnames is not None and list(reader.fieldnames) != self.columns:
                    raise ValueError(f"{self.file}: columns {reader.fieldnames} are not this run's "
                                     f"{self.columns}")
                rows = [r for r in reader if int(r["step"]) <= resume_step]
        run.path.mkdir(parents=True, exist_ok=True)
        with open(self.file, "w", newline="") as f:
            w = csv.DictWriter(f, self.columns)
            w.writeheader()
            w.writerows(rows)
        self.tb = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # tensorboard is a dependency; keep CSV going without it
                log.warning("tensorboard is not installed: metrics go to %s only", self.file)
                SummaryWriter = None
            if SummaryWriter is not None:
                purge = resume_step + 1 if resume_step is not None else None
                self.tb = SummaryWriter(log_dir=str(run.path / "tb"), purge_step=purge)

    def log(self, step: int, split: str, values: dict[str, Any]) -> None:
        row = {"step": step, "split": split, **{k: values.get(k, "") for k in self.columns[2:]}}
        with open(self.file, "a", newline="") as f:
            csv.DictWriter(f, self.columns).writerow(row)
        if self.tb is not None:
            for k, v in values.items():
                if isinstance(v, (int, float)):
                    self.tb.add_scalar(f"{split}/{k}", v, step)

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


def read_metrics(path: str | Path, file: str = "metrics.csv") -> list[dict[str, Any]]:
    """A run's metrics file (``file`` in a run directory, or the CSV file ``path``) as dicts, numbers
    converted (``split`` stays a string, empty cells are None)."""
    with open(Path(path) / file if Path(path).is_dir() else path, newline="") as f:
        rows = list(csv.DictReader(f))
    out = []
    for r in rows:
        out.append({k: (r[k] if k == "split" else (float(r[k]) if r[k] != "" else None)) for k in r})
    return out
