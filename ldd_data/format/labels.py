"""Label sets: actions inferred for an action-free dataset, stored beside its steps, never in them.

A label set ``NAME`` of a native dataset is the folder ``labels/NAME/`` (format 1.3, ``LABELS_SINCE``):

- ``labels.json``: its own manifest, the commit point (replaced atomically): the model that made the
  labels (identity and sha256), when, ``n_actions``, and per labelled dataset shard its id, first
  step, step count and the sha256 of that shard's ``steps.parquet`` (so a label set is tied to the
  exact steps it labels), the files with their sizes and sha256, and running statistics;
- ``NNNNNN.parquet``, one per dataset shard: ``step`` (the global step, the key), ``action`` (int64,
  null where there is no next observation to infer from: an episode's last step) and
  ``action_confidence`` (float32, the model's probability of that action).

The dataset's own manifest is never touched: its fingerprint, its writers and older readers (which
ignore ``labels/``) are unaffected, and several label sets coexist. A labelling run commits shard by
shard (file renamed into place, then the label manifest), so a killed run leaves the dataset and every
committed shard valid, and the next run labels only the shards still missing.

``LabelledDataset(dataset, labels)`` is the same dataset read with a label set's actions:
``action`` from the set, ``action_source = "pseudo:NAME"`` where it has one (``"none"`` elsewhere),
and an extra scalar field ``action_confidence``.
"""
from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .dataset import Dataset
from .files import DatasetError, read_json
from .manifest import SHARDS, object_problems, shard_dir_name
from .schema import LABELS_SINCE, FieldSpec, SchemaError, version_tuple

LABELS = "labels"
LABEL_MANIFEST = "labels.json"
LABEL_FORMAT = "ldd-labels"
LABEL_FORMAT_VERSION = LABELS_SINCE  # the format version that defines label sets
CONFIDENCE = FieldSpec("action_confidence", "float32", (), "scalar",
                       "the labelling model's probability of the action (label sets only)")
REQUIRED = ("format", "format_version", "name", "dataset", "model", "n_actions", "created_at", "shards",
            "files", "stats")


def label_name_problem(name: object) -> str | None:
    """Why ``name`` cannot name a label set (a folder, a Hub config and ``pseudo:NAME``), or None."""
    if not isinstance(name, str) or not name or not all(c.isalnum() or c in "_-" for c in name) \
            or not name.isascii():
        return f"label set name {name!r}: use letters, digits, _ and - only"
    return None


def label_schema() -> pa.Schema:
    return pa.schema([pa.field("step", pa.int64(), nullable=False), pa.field("action", pa.int64()),
                      pa.field("action_confidence", pa.float32())])


def label_dir(root: str | os.PathLike, name: str) -> Path:
    bad = label_name_problem(name)
    if bad:
        raise SchemaError(bad)
    return Path(root) / LABELS / name


def label_file(shard_id: int) -> str:
    return f"{shard_dir_name(shard_id)}.parquet"


def list_label_sets(root: str | os.PathLike) -> list[str]:
    """Names of the label sets of a dataset directory (folders with a label manifest), sorted."""
    d = Path(root) / LABELS
    if not d.is_dir():
        return []
    return sorted(p.name for p in d.iterdir()
                  if (p / LABEL_MANIFEST).is_file() and not label_name_problem(p.name))


def steps_sha256(dataset_manifest: dict[str, Any], shard_id: int) -> str | None:
    """The sha256 the dataset's manifest lists for a shard's ``steps.parquet`` (None: not listed)."""
    info = dataset_manifest["files"].get(f"{SHARDS}/{shard_dir_name(shard_id)}/steps.parquet")
    return info.get("sha256") if isinstance(info, dict) else None


def check_label_manifest(m: Any) -> list[str]:
    """Structural problems of a label manifest (empty when it can be read)."""
    problems = object_problems(m, REQUIRED, "not a JSON object")
    if problems:
        return problems
    if m["format"] != LABEL_FORMAT:
        problems.append(f"format is {m['format']!r}, not {LABEL_FORMAT!r}")
    try:
        v = version_tuple(m["format_version"])
        if v[0] != version_tuple(LABEL_FORMAT_VERSION)[0] or v > version_tuple(LABEL_FORMAT_VERSION):
            problems.append(f"format version {m['format_version']} is newer than this reader's label sets "
                            f"({LABEL_FORMAT_VERSION}); upgrade ldd")
    except ValueError:
        problems.append(f"format version {m['format_version']!r} is not a version")
    bad = label_name_problem(m["name"])
    if bad:
        problems.append(bad)
    if not isinstance(m["n_actions"], int) or m["n_actions"] < 1:
        problems.append(f"n_actions {m['n_actions']!r} is not a positive integer")
    if not isinstance(m["shards"], list) or not all(isinstance(s, dict) and {"id", "start", "steps"} <= set(s)
                                                     for s in m["shards"]):
        problems.append("shards is not a list of {id, start, steps, ...}")
    return problems


def coverage_problem(labels: dict[str, Any], dataset_manifest: dict[str, Any], where: str) -> str | None:
    """Why a label set does not label exactly the dataset's current steps, or None: every dataset
    shard labelled, each with the same first step, step count and ``steps.parquet`` sha256."""
    have = {s["id"]: s for s in labels["shards"]}
    stale, missing = [], 0
    for s in dataset_manifest["shards"]:
        got = have.get(s["id"])
        if got is None:
            missing += 1
        elif (got["start"], got["steps"]) != (s["start"], s["steps"]) or \
                got.get("steps_sha256") != steps_sha256(dataset_manifest, s["id"]):
            stale.append(s["id"])
    extra = sorted(set(have) - {s["id"] for s in dataset_manifest["shards"]})
    if stale or extra:
        return (f"{where}: label set {labels['name']!r} was made for other steps (shards "
                f"{(stale + extra)[:5]} differ from the dataset's); label the dataset again under a new name")
    if missing:
        return (f"{where}: label set {labels['name']!r} covers {len(have)} of "
                f"{len(dataset_manifest['shards'])} shards (an interrupted labelling run, or steps added "
                f"since): rerun `ldd-data label` with --name {labels['name']} to complete it")
    return None


class StepLabels:
    """A label set's actions by global step, read per dataset shard (``get(start, stop)``).

    ``pieces``: (first step, step count, Parquet path) per shard, in step order."""

    def __init__(self, name: str, manifest: dict[str, Any], pieces: list[tuple[int, int, Path]]):
        self.name, self.manifest = name, manifest
        self.pieces = sorted(pieces)
        self._starts = np.asarray([p[0] for p in self.pieces], np.int64)
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    @classmethod
    def of_local(cls, root: str | os.PathLike, name: str, dataset_manifest: dict[str, Any]) -> StepLabels:
        """The committed label set ``name`` of the dataset directory ``root`` (refused, in one line,
        when it is missing, damaged, or does not cover the dataset's current steps)."""
        d = label_dir(root, name)
        mpath = d / LABEL_MANIFEST
        if not mpath.is_file():
            have = list_label_sets(root)
            raise DatasetError(f"{Path(root)}: no label set {name!r} (it has "
                               f"{', '.join(have) if have else 'none'}; make one with ldd-data label)")
        m = read_json(mpath)
        problems = check_label_manifest(m)
        if problems:
            raise DatasetError(f"{mpath}: " + "; ".join(problems))
        bad = coverage_problem(m, dataset_manifest, str(mpath))
        if bad:
            raise DatasetError(bad)
        return cls(name, m, [(s["start"], s["steps"], d / label_file(s["id"])) for s in m["shards"]])

    def _piece(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        got = self._cache.get(i)
        if got is None:
            start, n, path = self.pieces[i]
            got = self._cache[i] = read_label_file(path, start, n, self.manifest["n_actions"])
            if len(self._cache) > 8:  # a few shards' worth: reads are sequential
                self._cache.pop(next(iter(self._cache)))
        return got

    def get(self, start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
        """(action int64 ``[stop - start]``, -1 where none; confidence float32, NaN where none)."""
        act = np.full(stop - start, -1, np.int64)
        conf = np.full(stop - start, np.nan, np.float32)
        i = max(0, int(np.searchsorted(self._starts, start, side="right")) - 1)
        pos = start
        while pos < stop and i < len(self.pieces):
            s0, n, _ = self.pieces[i]
            lo, hi = max(pos, s0), min(stop, s0 + n)
            if hi > lo:
                a, c = self._piece(i)
                act[lo - start:hi - start] = a[lo - s0:hi - s0]
                conf[lo - start:hi - start] = c[lo - s0:hi - s0]
                pos = hi
            i += 1
        return act, conf


def read_label_file(path: Path, start: int, n: int, n_actions: int) -> tuple[np.ndarray, np.ndarray]:
    """One shard's labels as arrays (action -1 / confidence NaN where null), checked: the schema, one
    row per step ``start .. start + n - 1`` in order, actions in ``[0, n_actions)``."""
    try:
        t = pq.read_table(path, page_checksum_verification=True)
    except FileNotFoundError:
        raise DatasetError(f"{path}: missing (listed in the label manifest)") from None
    except (OSError, pa.ArrowException) as e:
        raise DatasetError(f"{path}: unreadable Parquet ({e})") from None
    if not t.schema.equals(label_schema(), check_metadata=False):
        raise DatasetError(f"{path}: columns {t.schema.names} with types other than a label file's "
                           f"(step int64, action int64, action_confidence float32)")
    step = t["step"].to_numpy()
    if t.num_rows != n or not np.array_equal(step, np.arange(start, start + n)):
        raise DatasetError(f"{path}: does not hold one row per step {start}..{start + n - 1} in order")
    act = t["action"].fill_null(-1).to_numpy().astype(np.int64)
    conf = t["action_confidence"].to_numpy(zero_copy_only=False).astype(np.float32)
    if np.any(act >= n_actions) or np.any(act < -1):
        raise DatasetError(f"{path}: actions outside [0, {n_actions})")
    return act, conf


class LabelledDataset(Dataset):
    """``inner`` read with the actions of ``labels`` (a :class:`StepLabels`): ``action`` from the set,
    ``action_source`` ``pseudo:NAME`` where it has an action and ``none`` elsewhere, and the scalar
    field ``action_confidence``. Everything else is ``inner``'s (text ids included)."""

    def __init__(self, inner: Dataset, labels: StepLabels):
        self.inner, self.labels = inner, labels
        self.source = f"pseudo:{labels.name}"
        # the label set is part of what this dataset is (stream cursors, vocabulary caches)
        used = {"name": labels.name, "model": labels.manifest["model"], "files": labels.manifest.get("files")}
        self.manifest = {**inner.manifest, "label_set": used}
        self.fields = [*inner.fields, CONFIDENCE]
        if hasattr(inner, "root"):
            self.root = inner.root

    def __repr__(self) -> str:
        return f"LabelledDataset({self.inner!r}, labels={self.labels.name!r})"

    @property
    def episodes(self) -> pa.Table:
        return self.inner.episodes

    @property
    def direct_reads(self) -> bool:  # type: ignore[override]
        return self.inner.direct_reads

    @property
    def decodes_ahead(self) -> bool:  # type: ignore[override]
        return self.inner.decodes_ahead

    def set_chunk_cache(self, max_chunks: int | None = None) -> None:
        self.inner.set_chunk_cache(max_chunks)

    def set_decode_threads(self, n: int) -> None:
        self.inner.set_decode_threads(n)

    def decode_ahead(self, spans, names) -> None:
        self.inner.decode_ahead(spans, [n for n in names if n not in ("action", CONFIDENCE.name)])

    def text_values(self, name: str) -> list[str]:
        return self.inner.text_values(name)

    def text_codes(self, start: int, stop: int, name: str) -> np.ndarray:
        return self.inner.text_codes(start, stop, name)

    def _inner_fields(self, fields: Iterable[str] | None) -> list[str] | None:
        return None if fields is None else [n for n in fields if n != CONFIDENCE.name]

    def read(self, start: int, stop: int, fields: Iterable[str] | None = None):
        fields = None if fields is None else list(fields)
        table, dense = self.inner.read(start, stop, self._inner_fields(fields))
        act, conf = self.labels.get(start, stop)
        has = act >= 0
        source = pa.array(np.where(has, self.source, "none").tolist(), pa.string())
        table = table.set_column(table.schema.get_field_index("action_source"), "action_source", source)
        if "action" in table.column_names:
            col = pa.array(act, pa.int64(), mask=~has)
            table = table.set_column(table.schema.get_field_index("action"), "action", col)
        if fields is None or CONFIDENCE.name in fields:
            col = pa.array(conf, pa.float32(), mask=~has)
            at = table.schema.get_field_index("action_source")
            table = table.add_column(at, CONFIDENCE.name, col)
        return table, dense

    def steps(self, start: int, stop: int, fields: Iterable[str] | None = None) -> dict[str, Any]:
        fields = None if fields is None else list(fields)
        out = self.inner.steps(start, stop, self._inner_fields(fields))
        act, conf = self.labels.get(start, stop)
        out["action_source"] = [self.source if a >= 0 else "none" for a in act.tolist()]
        if "action" in out:
            out["action"] = act
        if fields is None or CONFIDENCE.name in fields:
            out[CONFIDENCE.name] = conf
        return out

    def read_into(self, start: int, stop: int, out: dict[str, np.ndarray]) -> None:
        mine = {n: a for n, a in out.items() if n in ("action", CONFIDENCE.name)}
        rest = {n: a for n, a in out.items() if n not in mine}
        if rest:
            self.inner.read_into(start, stop, rest)
        if mine:
            act, conf = self.labels.get(start, stop)
            if "action" in mine:
                mine["action"][...] = act
            if CONFIDENCE.name in mine:
                mine[CONFIDENCE.name][...] = conf


class MemoryLabels(StepLabels):
    """A label set held as whole arrays (the Hub export's: its rows are in split order, not by step)."""

    def __init__(self, name: str, manifest: dict[str, Any], action: np.ndarray, confidence: np.ndarray):
        self.name, self.manifest = name, manifest
        self.action, self.confidence = action, confidence

    def get(self, start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
        return self.action[start:stop].copy(), self.confidence[start:stop].copy()


def open_labels(ds: Dataset, name: str) -> LabelledDataset:
    """``ds`` read with its label set ``name``: a native directory's ``labels/NAME/``, or the
    ``labels/NAME/`` an export carries (``write_export``)."""
    root = getattr(ds, "root", None)
    if root is None:
        raise DatasetError(f"{ds.name}: this backend has no label sets")
    if "export" not in ds.manifest:
        return LabelledDataset(ds, StepLabels.of_local(root, name, ds.manifest))
    sets = ds.manifest.get("label_sets") or {}
    if name not in sets:
        raise DatasetError(f"{root}: the export has no label set {name!r} (it has "
                           f"{', '.join(sorted(sets)) or 'none'})")
    d = label_dir(root, name)
    act = np.full(ds.num_steps, -1, np.int64)
    conf = np.full(ds.num_steps, np.nan, np.float32)
    n_actions = int(sets[name]["n_actions"])
    for f in sorted(d.glob("*/*.parquet")):
        try:
            t = pq.read_table(f, columns=["step", "action", "action_confidence"])
        except (OSError, pa.ArrowException) as e:
            raise DatasetError(f"{f}: unreadable Parquet ({e})") from None
        step = t["step"].to_numpy()
        a = t["action"].fill_null(-1).to_numpy().astype(np.int64)
        if step.size and (step.min() < 0 or step.max() >= ds.num_steps or a.max() >= n_actions):
            raise DatasetError(f"{f}: steps or actions outside the dataset's")
        act[step] = a
        conf[step] = t["action_confidence"].to_numpy(zero_copy_only=False).astype(np.float32)
    return LabelledDataset(ds, MemoryLabels(name, sets[name], act, conf))


def write_export(ds: Dataset, out: Path, splits: list[str]) -> dict[str, Any]:
    """Write each complete label set of a native dataset ``ds`` into the export folder ``out`` as
    ``labels/NAME/<split>/part-00000.parquet`` (``step``, ``episode_id``, ``t``, ``action``,
    ``action_confidence``; rows in the order of the split's steps), its own Hub config. Returns what
    the export manifest says of them (``label_sets``). An incomplete set is left out, with a warning."""
    import logging
    root = getattr(ds, "root", None)
    if root is None or "export" in ds.manifest or isinstance(ds, LabelledDataset):
        return {}
    out_sets: dict[str, Any] = {}
    ep = ds.episodes
    for name in list_label_sets(root):
        try:
            labels = StepLabels.of_local(root, name, ds.manifest)
        except DatasetError as e:
            logging.getLogger(__name__).warning("export: label set %s left out: %s", name, e)
            continue
        rows = {}
        for split in splits:
            mask = np.asarray([s == split for s in ep["split"].to_pylist()], bool)
            offs, lens = ep["offset"].to_numpy()[mask], ep["length"].to_numpy()[mask]
            ids = ep["episode_id"].to_numpy()[mask]
            step = np.concatenate([np.arange(o, o + n) for o, n in zip(offs, lens)]) if len(offs) else \
                np.zeros(0, np.int64)
            act = np.full(step.size, -1, np.int64)
            conf = np.full(step.size, np.nan, np.float32)
            at = 0
            for o, n in zip(offs, lens):
                act[at:at + n], conf[at:at + n] = labels.get(int(o), int(o + n))
                at += n
            has = act >= 0
            t = pa.table({"step": pa.array(step, pa.int64()),
                          "episode_id": pa.array(np.repeat(ids, lens).astype(np.int64), pa.int64()),
                          "t": pa.array((step - np.repeat(offs, lens)).astype(np.int64), pa.int64()),
                          "action": pa.array(act, pa.int64(), mask=~has),
                          "action_confidence": pa.array(conf, pa.float32(), mask=~has)})
            d = out / LABELS / name / split
            d.mkdir(parents=True, exist_ok=True)
            pq.write_table(t, d / "part-00000.parquet", compression="zstd", write_page_checksum=True)
            rows[split] = int(step.size)
        m = labels.manifest
        out_sets[name] = {"model": m["model"], "n_actions": m["n_actions"], "created_at": m["created_at"],
                          "stats": m["stats"], "splits": rows}
    return out_sets


def export_configs(manifest: dict[str, Any]) -> list[dict[str, Any]]:
    """The dataset card's Hub configs of the exported label sets (``labels_NAME``)."""
    return [{"config_name": f"labels_{name}",
             "data_files": [{"split": s, "path": f"{LABELS}/{name}/{s}/*.parquet"} for s in info["splits"]]}
            for name, info in sorted((manifest.get("label_sets") or {}).items())]
