"""``ldd-data label``: write a label set (``format/labels.py``) with a labelling model.

The model comes from a *labeller*: a function ``open(run_dir) -> Labeller`` that a package
installed with ldd registers under the entry-point group ``ldd.labellers`` (``ldd_train`` registers
``idm``, the inverse-dynamics model of ``ldd-train idm``). A run directory says which labeller reads
it in its ``labeller.json`` (``{"labeller": "idm", ...}``). So ``ldd_data`` never imports the
training package, and only code that is installed, never code named by a file, is run.

:func:`label_dataset` is the loop: for each dataset shard not yet in the label set, the labeller's
actions for its steps go to ``labels/NAME/NNNNNN.parquet`` (written to a temporary name, renamed
into place), then the label manifest is replaced to list it (the commit). A killed run leaves every
committed shard; the next run with the same model carries on; a run with another model is refused
(a label set is one model's).

``engine="ray"``: the shards are labelled by Ray tasks (``parallel.ray_map``, the Ray path every bulk
job shares), one shard a task, the labeller shipped to them once through Ray's object store; this
process still writes every label file and commits the manifest as each shard's labels come back, so a
label set is the same whichever engine made it, and a killed run resumes the same way. On a cluster
(``RAY_ADDRESS``) each node must read the dataset at the same path and import the labeller's code
(ldd installed there): docs/cluster.md.
"""
from __future__ import annotations

import json
import logging
import os
import time
from contextlib import closing
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from .format.files import DatasetError, atomic_write_json, fsync_dir, read_json, sha256_file
from .format.labels import (LABEL_FORMAT, LABEL_FORMAT_VERSION, LABEL_MANIFEST, LABELS,
                            check_label_manifest, label_dir, label_file, label_name_problem, label_schema,
                            steps_sha256)
from .format.reader import LocalDataset
from .format.recovery import WriterLock
from .format.schema import SchemaError
from .version import __version__

log = logging.getLogger(__name__)

ENTRY_POINTS = "ldd.labellers"
RUN_FILE = "labeller.json"


class Labeller(Protocol):
    """What ``ldd-data label`` needs of a model."""

    identity: dict[str, Any]   # JSON: kind, run directory, checkpoint, and "sha256" of the weights
    n_actions: int

    def label(self, ds: LocalDataset, start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
        """Actions (int64, -1 where none can be inferred) and their probabilities (float32) for the
        steps ``[start, stop)`` of ``ds`` (whole episodes: a dataset shard)."""
        ...


def open_labeller(run_dir: str | Path) -> Labeller:
    """The labeller that ``run_dir/labeller.json`` names, from the installed entry points."""
    from importlib.metadata import entry_points  # only here: scanning metadata costs ~50 ms
    path = Path(run_dir) / RUN_FILE
    if not path.is_file():
        raise DatasetError(f"{run_dir}: not a labelling model (no {RUN_FILE}; train one with ldd-train idm)")
    spec = read_json(path)
    kind = spec.get("labeller") if isinstance(spec, dict) else None
    found = {ep.name: ep for ep in entry_points(group=ENTRY_POINTS)}
    if kind not in found:  # a stale ldd.egg-info of a source checkout on sys.path hides the installed one
        from importlib.metadata import distributions
        found = {ep.name: ep for d in distributions() for ep in d.entry_points if ep.group == ENTRY_POINTS}
    if kind not in found:
        raise DatasetError(f"{path}: labeller {kind!r} is not installed (installed: "
                           f"{', '.join(sorted(found)) or 'none'}; `pip install -e .` registers ldd's)")
    return found[kind].load()(run_dir)


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def _new_manifest(ds: LocalDataset, name: str, labeller: Labeller) -> dict[str, Any]:
    return {"format": LABEL_FORMAT, "format_version": LABEL_FORMAT_VERSION, "name": name,
            "dataset": {"name": ds.name, "steps": ds.num_steps, "shards": len(ds.shards)},
            "model": dict(labeller.identity), "n_actions": int(labeller.n_actions),
            "created_by": {"tool": "ldd", "version": __version__}, "created_at": _now(), "updated_at": _now(),
            "shards": [], "files": {},
            "stats": {"steps": 0, "labelled": 0, "confidence_sum": 0.0, "histogram": {}}}


def _open_existing(d: Path, ds: LocalDataset, name: str, labeller: Labeller) -> dict[str, Any] | None:
    mpath = d / LABEL_MANIFEST
    if not mpath.is_file():
        return None
    m = read_json(mpath)
    problems = check_label_manifest(m)
    if problems:
        raise DatasetError(f"{mpath}: " + "; ".join(problems))
    if m["model"].get("sha256") != labeller.identity.get("sha256"):
        was, now = str(m["model"].get("sha256"))[:12], str(labeller.identity.get("sha256"))[:12]
        raise DatasetError(f"{mpath}: label set {name!r} was made by another model (sha256 {was}..., this "
                           f"one {now}...): choose another --name, or remove {d} to relabel")
    return m


def _shard_stats(act: np.ndarray, conf: np.ndarray) -> dict[str, Any]:
    has = act >= 0
    values, counts = np.unique(act[has], return_counts=True)
    return {"steps": int(act.size), "labelled": int(has.sum()), "confidence_sum": float(conf[has].sum()),
            "histogram": {str(int(v)): int(c) for v, c in zip(values, counts)}}


def _add_stats(total: dict[str, Any], s: dict[str, Any]) -> None:
    for k in ("steps", "labelled", "confidence_sum"):
        total[k] += s[k]
    for v, c in s["histogram"].items():
        total["histogram"][v] = total["histogram"].get(v, 0) + c


def _label_shard(labeller: Labeller, root: str, shard: str, start: int, stop: int):
    """One Ray task: (shard id, actions, probabilities) of one dataset shard."""
    act, conf = labeller.label(LocalDataset(root), start, stop)
    return shard, act, conf


def label_dataset(path: str | Path, name: str, labeller: Labeller, progress: bool = False,
                  stop_after: int | None = None, engine: str = "local", workers: int = 2) -> dict[str, Any]:
    """Label every shard of the dataset at ``path`` not yet in label set ``name``; returns a summary.
    ``stop_after``: commit at most that many shards this run (tests and budgets; rerun to go on).
    ``engine``: ``local`` (this process) or ``ray`` (Ray tasks; ``workers`` CPUs on a local Ray)."""
    if engine not in ("local", "ray"):
        raise ValueError(f"engine {engine!r}: use local or ray")
    bad = label_name_problem(name)
    if bad:
        raise SchemaError(bad)
    ds = LocalDataset(path)
    d = label_dir(ds.root, name)
    d.mkdir(parents=True, exist_ok=True)
    with WriterLock(d):  # one labelling run per label set; dataset writers are not concerned
        m = _open_existing(d, ds, name, labeller) or _new_manifest(ds, name, labeller)
        if m["n_actions"] != int(labeller.n_actions):
            raise DatasetError(f"{d / LABEL_MANIFEST}: {m['n_actions']} actions, the model has "
                               f"{labeller.n_actions}")
        done = {s["id"] for s in m["shards"]}
        todo = [s for s in ds.shards if s["id"] not in done]
        for s in [s for s in ds.shards if s["id"] in done]:
            have = next(x for x in m["shards"] if x["id"] == s["id"])
            if have.get("steps_sha256") != steps_sha256(ds.manifest, s["id"]):
                raise DatasetError(f"{d / LABEL_MANIFEST}: shard {s['id']} was labelled from other steps; "
                                   f"label the dataset under a new name")
        for p in d.glob(".*.tmp-*"):  # a killed run's half-written file
            p.unlink(missing_ok=True)
        todo = todo if stop_after is None else todo[:max(0, stop_after)]
        bar = tqdm(total=sum(s["steps"] for s in todo), unit="step", desc=f"label {name}",
                   disable=not progress)
        by_id = {s["id"]: s for s in todo}
        if engine == "ray":
            from .parallel import ray_map
            calls = [(str(ds.root), s["id"], int(s["start"]), int(s["start"]) + int(s["steps"]))
                     for s in todo]
            results = ray_map(_label_shard, calls, workers, str(d), shared=labeller)
        else:
            results = ((s["id"], *labeller.label(ds, int(s["start"]), int(s["start"]) + int(s["steps"])))
                       for s in todo)
        committed = 0
        with closing(results):   # a failed commit stops the Ray tasks too
            for sid, act, conf in results:
                s = by_id[sid]
                start, n = int(s["start"]), int(s["steps"])
                act, conf = np.asarray(act, np.int64), np.asarray(conf, np.float32)
                if act.shape != (n,) or conf.shape != (n,):
                    raise DatasetError(f"{d}: the labeller gave {act.shape} actions for shard {s['id']} of "
                                       f"{n} steps")
                if np.any(act >= labeller.n_actions) or np.any(act < -1):
                    raise DatasetError(f"{d}: the labeller gave actions outside [0, {labeller.n_actions})")
                has = act >= 0
                table = pa.table({"step": pa.array(np.arange(start, start + n), pa.int64()),
                                  "action": pa.array(act, pa.int64(), mask=~has),
                                  "action_confidence": pa.array(conf, pa.float32(), mask=~has)},
                                 schema=label_schema())
                fname = label_file(s["id"])
                tmp = d / f".{fname}.tmp-{os.getpid()}"
                pq.write_table(table, tmp, compression="zstd", write_page_checksum=True)
                tmp.replace(d / fname)
                fsync_dir(d)
                rel = f"{LABELS}/{name}/{fname}"
                m = json.loads(json.dumps(m))  # a copy: the committed one stays as it was if this fails
                m["files"][rel] = {"bytes": (d / fname).stat().st_size, "sha256": sha256_file(d / fname)}
                m["shards"].append({"id": s["id"], "start": start, "steps": n,
                                    "steps_sha256": steps_sha256(ds.manifest, s["id"])})
                m["shards"].sort(key=lambda x: x["start"])   # Ray's shards come back as they finish
                _add_stats(m["stats"], _shard_stats(act, conf))
                m["dataset"] = {"name": ds.name, "steps": ds.num_steps, "shards": len(ds.shards)}
                m["updated_at"] = _now()
                atomic_write_json(d / LABEL_MANIFEST, m)
                committed += 1
                bar.update(n)
        bar.close()
    st = m["stats"]
    return {"dataset": str(ds.root), "label_set": name, "shards": len(m["shards"]), "of": len(ds.shards),
            "committed_now": committed, "labelled_steps": st["labelled"],
            "mean_confidence": st["confidence_sum"] / st["labelled"] if st["labelled"] else None,
            "model": m["model"]}


def label_set_summary(root: str | Path, name: str, dataset_manifest: dict[str, Any]) -> dict[str, Any]:
    """What ``ldd-data stats`` says of a label set: read from its manifest, nothing rescanned."""
    from .format.labels import coverage_problem
    m = read_json(label_dir(root, name) / LABEL_MANIFEST)
    st = m.get("stats", {})
    labelled = st.get("labelled", 0)
    problem = coverage_problem(m, dataset_manifest, name) if not check_label_manifest(m) else "damaged"
    return {"shards": len(m.get("shards", [])), "of": len(dataset_manifest["shards"]),
            "complete": problem is None, "labelled_steps": labelled, "n_actions": m.get("n_actions"),
            "mean_confidence": st.get("confidence_sum", 0.0) / labelled if labelled else None,
            "histogram": st.get("histogram", {}), "model": m.get("model", {}),
            "created_at": m.get("created_at")}


def label_sets_stats(ds) -> dict[str, Any]:
    """``label_set_summary`` of every label set of ``ds`` (a native directory, or what an export says)."""
    from .format.labels import list_label_sets
    root = getattr(ds, "root", None)
    if root is None:
        return {}
    if "export" in ds.manifest:
        return {n: {"shards": None, "of": None, "complete": True,
                    "labelled_steps": i["stats"].get("labelled", 0),
                    "n_actions": i["n_actions"], "histogram": i["stats"].get("histogram", {}),
                    "mean_confidence": (i["stats"]["confidence_sum"] / i["stats"]["labelled"]
                                        if i["stats"].get("labelled") else None),
                    "model": i["model"], "created_at": i.get("created_at")}
                for n, i in (ds.manifest.get("label_sets") or {}).items()}
    return {n: label_set_summary(root, n, ds.manifest) for n in list_label_sets(root)}
