"""Integrity checks of a native dataset: schema, offsets, lengths, checksums."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from .format.files import DatasetError, read_json, sha256_file
from .format.labels import (LABEL_MANIFEST, LABELS, check_label_manifest, coverage_problem, label_file,
                            read_label_file)
from .format.manifest import MANIFEST, SHARDS, check_manifest, shard_dir_name
from .format.recovery import WriterLock
from .format.schema import ACTION_SOURCE_RE, FieldSpec, episode_schema, normalise_fields, step_schema
from .hub import EXPORT_MANIFEST, HubDataset
from .parallel import WORKERS_DIR


@dataclass
class Report:
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    checked_files: int = 0

    @property
    def ok(self) -> bool:
        return not self.problems


def validate(path: str | Path, checksums: bool = True, progress: bool = False) -> Report:
    """Every problem found, not just the first. ``checksums=False`` skips hashing the data files."""
    root = Path(path)
    rep = Report()
    P = rep.problems.append
    if not (root / MANIFEST).exists() and (root / EXPORT_MANIFEST).exists():
        return validate_export(root, rep)
    try:
        m = read_json(root / MANIFEST)
    except DatasetError as e:
        P(str(e))
        return rep
    structural = check_manifest(m)
    if structural:
        rep.problems += [f"{root / MANIFEST}: {p}" for p in structural]
        return rep
    fields = normalise_fields(FieldSpec.from_json(f) for f in m["fields"])
    if [f.to_json() for f in fields] != m["fields"]:
        P(f"{root / MANIFEST}: field list lacks the action field or is not normalised")

    # 1. files: present, right size, right hash; nothing unlisted inside shards.
    files = m["files"]
    listed = tqdm(sorted(files.items()), desc="checksums", unit="file", disable=not progress)
    check_files(root, listed, "the manifest", "manifest", checksums, rep)
    listed_dirs = {f"{SHARDS}/{shard_dir_name(s['id'])}" for s in m["shards"]}
    if (root / SHARDS).is_dir():
        for p in sorted((root / SHARDS).rglob("*")):
            rel = p.relative_to(root).as_posix()
            if p.is_file() and rel not in files:
                top = "/".join(rel.split("/")[:2])
                (rep.warnings if top not in listed_dirs else rep.problems).append(
                    f"{p}: not in the manifest"
                    + (" (left by an interrupted writer; the next writer removes it)"
                       if top not in listed_dirs else ""))

    # Worker folders of a parallel run: in use while the run holds the lock, else left by one killed
    # before its merge (the next run of the same ingest merges them) or after it (removes them).
    workers = root / WORKERS_DIR
    if workers.is_dir() and any(workers.iterdir()):
        if WriterLock(root).busy():
            rep.warnings.append(f"{workers}: worker folders of the parallel run writing this dataset now")
        else:
            P(f"{workers}: worker folders left by an interrupted parallel run (not part of the dataset; "
              f"rerun the same ingest to merge or remove them)")

    # 2. shards tile the step range.
    pos = 0
    for s in m["shards"]:
        if s["start"] != pos:
            P(f"{root / MANIFEST}: shard {s['id']} starts at step {s['start']}, expected {pos}")
        pos = s["start"] + s["steps"]
    if pos != m["counts"]["steps"]:
        P(f"{root / MANIFEST}: shards hold {pos} steps, counts say {m['counts']['steps']}")

    # 3. per shard: table schemas, row counts, arrays.
    sschema, eschema = step_schema(fields), episode_schema()
    episode_tables, step_cols = [], []
    dense = [f for f in fields if f.dense]
    for s in m["shards"]:
        d = root / SHARDS / shard_dir_name(s["id"])
        st = _read(d / "steps.parquet", P)
        et = _read(d / "episodes.parquet", P)
        if st is not None:
            if not st.schema.equals(sschema, check_metadata=False):
                P(f"{d / 'steps.parquet'}: schema differs from the declared fields")
            elif st.num_rows != s["steps"]:
                P(f"{d / 'steps.parquet'}: {st.num_rows} rows, manifest says {s['steps']}")
            else:
                step_cols.append(st.select(["episode_id", "t", "done", "action", "action_source"]))
        if et is not None:
            if not et.schema.equals(eschema, check_metadata=False):
                P(f"{d / 'episodes.parquet'}: schema differs from the episode table's")
            else:
                if et.num_rows != s["episodes"]:
                    P(f"{d / 'episodes.parquet'}: {et.num_rows} rows, manifest says {s['episodes']}")
                episode_tables.append(et)
        if dense:
            _check_arrays(d / "arrays.zarr", dense, s["steps"], P)

    # 4. episodes: unique ids, contiguous offsets, counts per split and source.
    if not episode_tables:
        if m["counts"]["episodes"]:
            P(f"{root / MANIFEST}: counts say {m['counts']['episodes']} episodes, none readable")
        return rep
    ep = pa.concat_tables(episode_tables).sort_by("offset")
    ids, offs, lens = (ep[c].to_numpy() for c in ("episode_id", "offset", "length"))
    if len(np.unique(ids)) != len(ids):
        P(f"{root}: duplicate episode ids")
    if np.any(lens < 1):
        P(f"{root}: episodes {ids[lens < 1].tolist()[:10]} have length < 1")
    expect = np.concatenate([[0], np.cumsum(lens)[:-1]])
    bad = np.nonzero(offs != expect)[0]
    for i in bad[:20]:
        P(f"{root}: episode {ids[i]} has offset {offs[i]}, expected {expect[i]} "
          "(offsets must tile the steps)")
    if lens.sum() != m["counts"]["steps"]:
        P(f"{root}: episode lengths sum to {lens.sum()}, counts say {m['counts']['steps']} steps")
    if len(ids) != m["counts"]["episodes"]:
        P(f"{root}: {len(ids)} episodes, counts say {m['counts']['episodes']}")
    for key in ("split", "source"):
        got: dict[str, list[int]] = {}
        for v, n in zip(ep[key].to_pylist(), lens.tolist()):
            c = got.setdefault(v, [0, 0])
            c[0] += 1
            c[1] += n
        want = {k: [v["episodes"], v["steps"]] for k, v in m["counts"][key + "s"].items()}
        if got != want:
            P(f"{root / MANIFEST}: counts per {key} {want} do not match the episodes table {got}")
    for split in set(ep["split"].to_pylist()) - set(m["splits"]):
        P(f"{root / MANIFEST}: split {split!r} is used by episodes but not listed")

    # 5. steps agree with episodes: ids, t = 0..length-1, done at the last step, action provenance.
    if step_cols and not bad.size and sum(t.num_rows for t in step_cols) == lens.sum():
        steps = pa.concat_tables(step_cols)
        want_id = np.repeat(ids, lens)
        want_t = np.arange(lens.sum()) - np.repeat(offs, lens)
        got_id, got_t = steps["episode_id"].to_numpy(), steps["t"].to_numpy()
        for name, got, want in (("episode_id", got_id, want_id), ("t", got_t, want_t)):
            wrong = np.nonzero(got != want)[0]
            if wrong.size:
                i = wrong[0]
                P(f"{root}: step {i}: {name} is {got[i]}, expected {want[i]} ({wrong.size} steps wrong)")
        done = steps["done"].to_numpy()
        want_done = np.zeros(len(done), bool)
        want_done[offs + lens - 1] = True
        if not np.array_equal(done, want_done):
            P(f"{root}: done marks are not exactly the last step of each episode")
        srcs = steps["action_source"]
        for v in set(srcs.unique().to_pylist()):
            if v is None or not ACTION_SOURCE_RE.match(v):
                P(f"{root}: action_source {v!r} is not none, logged or pseudo:<id>")
        is_none = np.asarray(pa.compute.equal(srcs, "none").to_numpy(zero_copy_only=False))
        has = np.asarray(steps["action"].is_valid().to_numpy(zero_copy_only=False))
        if np.any(is_none == has):
            P(f"{root}: action is null where action_source is not 'none', or set where it is")
    validate_label_sets(root, m, rep, checksums)
    return rep


def check_files(root: Path, listed, listed_in: str, says: str, checksums: bool, rep: Report) -> None:
    """Each listed file (``(relative path, {"bytes", "sha256"})``) is there, of its size and (with
    ``checksums``) its hash; problems name the list (``listed_in``, ``says``: as the message puts it)."""
    for rel, info in listed:
        p = root / rel
        if not p.is_file():
            rep.problems.append(f"{p}: missing (listed in {listed_in})")
            continue
        size = p.stat().st_size
        if size != info["bytes"]:
            rep.problems.append(f"{p}: {size} bytes, {says} says {info['bytes']} (truncated or rewritten)")
        elif checksums and sha256_file(p) != info["sha256"]:
            rep.problems.append(f"{p}: sha256 mismatch (file changed since it was written)")
        rep.checked_files += 1


def validate_label_sets(root: Path, m: dict, rep: Report, checksums: bool = True) -> None:
    """Every label set (``labels/NAME/``): its manifest, its files' sizes and hashes, that it labels
    the dataset's current steps, and each file's rows (one per step, in order, actions in range)."""
    P, W = rep.problems.append, rep.warnings.append
    top = root / LABELS
    if not top.is_dir():
        return
    for d in sorted(p for p in top.iterdir() if p.is_dir()):
        mpath = d / LABEL_MANIFEST
        if not mpath.is_file():
            W(f"{d}: a label set folder without {LABEL_MANIFEST} (a labelling run killed before its first "
              f"commit; the next run of it carries on)")
            continue
        try:
            lm = read_json(mpath)
        except DatasetError as e:
            P(str(e))
            continue
        structural = check_label_manifest(lm)
        if structural:
            rep.problems += [f"{mpath}: {p}" for p in structural]
            continue
        if lm["name"] != d.name:
            P(f"{mpath}: names label set {lm['name']!r}, its folder is {d.name!r}")
        check_files(root, sorted(lm["files"].items()), str(mpath), mpath.name, checksums, rep)
        for p in sorted(d.iterdir()):
            rel = p.relative_to(root).as_posix()
            if p.is_file() and p.name not in (".writer.lock", LABEL_MANIFEST) and rel not in lm["files"]:
                W(f"{p}: not in {mpath.name} (left by a killed labelling run; the next one replaces it)")
        cover = coverage_problem(lm, m, str(mpath))
        if cover is not None:
            (W if "covers" in cover else P)(cover)
        for s in lm["shards"]:
            p = d / label_file(s["id"])
            if p.is_file():
                try:
                    read_label_file(p, s["start"], s["steps"], lm["n_actions"])
                except DatasetError as e:
                    P(str(e))


def validate_export(root: Path, rep: Report) -> Report:
    """An exported Hub folder: every Parquet file readable, rows per split as the export says."""
    P = rep.problems.append
    try:
        m = read_json(root / EXPORT_MANIFEST)
    except DatasetError as e:
        P(str(e))
        return rep
    want = m.get("export", {}).get("splits", {})
    if not (root / "README.md").is_file():
        P(f"{root / 'README.md'}: missing (the dataset card names the configs and splits)")
    for split, rows in want.items():
        got = 0
        for sub in ("steps", "episodes"):
            files = sorted((root / sub / split).glob("*.parquet"))
            if not files:
                P(f"{root / sub / split}: no Parquet files")
            for f in files:
                try:
                    n = pq.ParquetFile(f).metadata.num_rows
                except (OSError, pa.ArrowException) as e:
                    P(f"{f}: unreadable Parquet ({e})")
                    continue
                rep.checked_files += 1
                if sub == "steps":
                    got += n
        if got != rows:
            P(f"{root / 'steps' / split}: {got} rows, the export says {rows}")
        for name, info in (m.get("label_sets") or {}).items():
            files = sorted((root / LABELS / name / split).glob("*.parquet"))
            try:
                n = sum(pq.ParquetFile(f).metadata.num_rows for f in files)
            except (OSError, pa.ArrowException) as e:
                P(f"{root / LABELS / name / split}: unreadable Parquet ({e})")
                continue
            if n != info["splits"].get(split, 0) or n != rows:
                P(f"{root / LABELS / name / split}: {n} label rows, the split has {rows} steps")
    if not rep.problems:
        try:
            ds = HubDataset(root)
            if sum(want.values()) != ds.num_steps or len(ds.episodes) != ds.num_episodes:
                P(f"{root}: {sum(want.values())} step rows and {len(ds.episodes)} episode rows, "
                  f"the manifest says {ds.num_steps} and {ds.num_episodes}")
        except DatasetError as e:
            P(str(e))
    return rep


def _read(path: Path, P) -> pa.Table | None:
    try:
        return pq.read_table(path, page_checksum_verification=True)
    except FileNotFoundError:
        P(f"{path}: missing")
    except (OSError, pa.ArrowException) as e:
        P(f"{path}: unreadable Parquet ({e})")
    return None


def _check_arrays(path: Path, dense: list[FieldSpec], n: int, P) -> None:
    meta = path / "zarr.json"
    if not meta.is_file():
        P(f"{meta}: missing")
        return
    for f in dense:
        amet = path / f.name / "zarr.json"
        try:
            a = json.loads(amet.read_text())
        except FileNotFoundError:
            P(f"{amet}: missing (field {f.name})")
            continue
        except (OSError, json.JSONDecodeError) as e:
            P(f"{amet}: unreadable ({e})")
            continue
        if a.get("shape") != [n, *f.shape]:
            P(f"{amet}: shape {a.get('shape')}, expected {[n, *f.shape]}")
        if a.get("data_type") != f.dtype:
            P(f"{amet}: data type {a.get('data_type')}, expected {f.dtype}")
