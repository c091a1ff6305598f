"""Hugging Face Hub compatibility: export a dataset to a Hub-ready folder, open one by repo id.

The exported folder is plain Parquet that ``datasets.load_dataset(folder)`` understands (dense
fields become fixed-shape ``Array2D``/``Array3D``/``List`` features), a README dataset card whose
YAML names the configs and splits, and ``ldd_manifest.json`` so that ``ldd_data.open`` gets the
field specs and statistics back. Uploading it is ``huggingface_hub.upload_large_folder``.
"""
from __future__ import annotations

import bisect
import json
import os
import re
import shutil
from collections.abc import Iterable
from functools import cached_property, partial
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from tqdm import tqdm

from .format.cache import LRU
from .format.dataset import Dataset
from .format import labels
from .format.files import DatasetError, atomic_write_json, read_json
from .format.schema import FieldSpec, episode_schema, split_problem, step_schema
from .version import __version__

EXPORT_MANIFEST = "ldd_manifest.json"
ROWS_PER_GROUP = 1024
FILE_ROWS = 1 << 17
REPO_ID_RE = re.compile(r"^[A-Za-z0-9][\w.\-]*/[\w.\-]+$")


def hf_feature(spec: FieldSpec):
    import datasets  # optional and ~1.5 s to import: only when exporting
    value = "string" if spec.dtype == "string" else spec.dtype
    if spec.list_of:
        return datasets.List(datasets.Value(spec.list_of))
    if not spec.shape:
        return datasets.Value(value)
    if len(spec.shape) == 1:
        return datasets.List(datasets.Value(value), length=spec.shape[0])
    cls = {2: datasets.Array2D, 3: datasets.Array3D, 4: datasets.Array4D,
           5: datasets.Array5D}.get(len(spec.shape))
    if cls is None:
        raise DatasetError(f"field {spec.name}: {len(spec.shape)}-d arrays have no Hub feature type")
    return cls(spec.shape, value)


def hf_step_features(fields: list[FieldSpec]):
    import datasets
    feats = {}
    for f in step_schema(fields):
        if not pa.types.is_list(f.type):  # list columns: hf_feature below
            feats[f.name] = datasets.Value(str(f.type) if str(f.type) != "bool" else "bool")
    feats.update({f.name: hf_feature(f) for f in fields})
    order = [f.name for f in step_schema(fields)] + [f.name for f in fields if f.dense]
    return datasets.Features({k: feats[k] for k in order})


def _dense_to_arrow(a: np.ndarray, spec: FieldSpec) -> pa.Array:
    """[n, *shape] numpy -> the Arrow storage of the matching Hub feature."""
    values = pa.array(np.ascontiguousarray(a).reshape(-1), spec.arrow_type)
    if len(spec.shape) == 1:
        return pa.FixedSizeListArray.from_arrays(values, spec.shape[0])
    arr = values
    for d in reversed(spec.shape):  # ArrayND storage: nested variable lists, innermost dimension first
        count = len(arr) // d
        arr = pa.ListArray.from_arrays(pa.array(np.arange(0, count * d + 1, d, dtype=np.int32)), arr)
    return arr


def _arrow_to_dense(col: pa.ChunkedArray | pa.Array, spec: FieldSpec) -> np.ndarray:
    col = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    if isinstance(col, pa.ExtensionArray):
        col = col.storage
    n = len(col)
    for _ in spec.shape:
        col = col.flatten()
    return np.asarray(col.to_numpy(zero_copy_only=False), dtype=spec.np_dtype).reshape(n, *spec.shape)


def _yaml_feature(name: str, spec: FieldSpec | None, arrow_type: pa.DataType) -> dict[str, Any]:
    """One feature in the dataset card's YAML (the Hub's documented `dataset_info` form)."""
    if spec is not None and spec.list_of:
        return {"name": name, "list": spec.list_of}
    if spec is None or not spec.shape:
        dtype = "string" if pa.types.is_string(arrow_type) else str(arrow_type)
        return {"name": name, "dtype": dtype}
    if len(spec.shape) == 1:
        return {"name": name, "list": spec.dtype, "length": spec.shape[0]}
    array = {"shape": list(spec.shape), "dtype": spec.dtype}
    return {"name": name, "dtype": {f"array{len(spec.shape)}_d": array}}


def _split_bytes(root: Path, sub: str, split: str) -> int:
    return sum(p.stat().st_size for p in (root / sub / split).glob("*.parquet"))


def dataset_card(manifest: dict[str, Any], splits: list[str], rows: dict[str, int], root: Path) -> str:
    import yaml  # only for the card

    fields = [FieldSpec.from_json(f) for f in manifest["fields"]]
    spec = {f.name: f for f in fields}
    step_feats = [_yaml_feature(f.name, spec.get(f.name), f.type) for f in step_schema(fields)]
    step_feats += [_yaml_feature(f.name, f, f.arrow_type) for f in fields if f.dense]
    ep_feats = [_yaml_feature(f.name, None, f.type) for f in episode_schema()] + [
        {"name": "split_offset", "dtype": "int64"}]
    counts = manifest["counts"]
    header = {
        "configs": [
            {"config_name": "steps", "default": True,
             "data_files": [{"split": s, "path": f"steps/{s}/*.parquet"} for s in splits]},
            {"config_name": "episodes",
             "data_files": [{"split": s, "path": f"episodes/{s}/*.parquet"} for s in splits]}],
        "dataset_info": [
            {"config_name": "steps", "features": step_feats,
             "splits": [{"name": s, "num_bytes": _split_bytes(root, "steps", s), "num_examples": rows[s]}
                        for s in splits]},
            {"config_name": "episodes", "features": ep_feats,
             "splits": [{"name": s, "num_bytes": _split_bytes(root, "episodes", s),
                         "num_examples": counts["splits"].get(s, {}).get("episodes", 0)} for s in splits]}],
        "tags": ["ldd", "action-free-demonstrations", "trajectories"],
    }
    header["configs"] += labels.export_configs(manifest)  # labels_NAME: one per label set
    lines = ["---", yaml.safe_dump(header, sort_keys=False, allow_unicode=True).rstrip(), "---", ""]
    lines += [f"# {manifest['name']}", "",
              f"Trajectories in the ldd unified format (version {manifest['format_version']}), exported by "
              f"ldd {__version__}. One row per step in the `steps` config, one per episode in `episodes`.",
              "",
              "| split | episodes | steps |", "| --- | --- | --- |"]
    for s in splits:
        c = counts["splits"].get(s, {"episodes": 0, "steps": 0})
        lines.append(f"| {s} | {c['episodes']} | {c['steps']} |")
    lines += ["", "## Fields", "", "| name | kind | dtype | shape | description |",
              "| --- | --- | --- | --- | --- |"]
    for f in fields:
        lines.append(f"| {f.name} | {f.kind} | {f.dtype} | {f.shape} | {f.description} |")
    licences = sorted({v.get("licence") for v in manifest["sources"].values() if v.get("licence")})
    lines += ["", "## Sources", "", f"{len(manifest['sources'])} source files; licences: "
              f"{', '.join(licences) or 'see each episode'}. Each episode row names its source file, its "
              "sha256 and the converter that made it.", "",
              "```python", "import ldd_data", "ds = ldd_data.open('<repo id or this folder>')",
              "ep = ds.episode(ds.episode_ids()[0])", "```", ""]
    return "\n".join(lines)


def export_hf(ds: Dataset, out: str | Path, chunk_steps: int = 4096,
              progress: bool = False) -> dict[str, Any]:
    """Write ``ds`` as a Hub-ready folder at ``out`` (replaced atomically); returns row counts per split."""
    out = Path(out)
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    features = hf_step_features(ds.fields)
    schema = features.arrow_schema
    storage_schema = pa.schema([pa.field(f.name, f.type.storage_type if isinstance(f.type, pa.ExtensionType)
                                         else f.type) for f in schema], metadata=schema.metadata)
    spec = {f.name: f for f in ds.fields}
    ep = ds.episodes
    splits = list(dict.fromkeys(ep["split"].to_pylist())) or ["train"]
    bad = [p for p in map(split_problem, splits) if p]
    if bad:  # a split is a folder of the export: a crafted name must not lead out of it
        shutil.rmtree(tmp, ignore_errors=True)
        raise DatasetError(f"{getattr(ds, 'root', ds)}: " + "; ".join(bad))
    rows_written: dict[str, int] = {}
    bar = tqdm(total=ds.num_steps, unit="step", desc="export", disable=not progress)
    ep_out_schema = episode_schema().append(pa.field("split_offset", pa.int64()))
    for split in splits:
        sub = ep.filter(pc.equal(ep["split"], split))
        (tmp / "steps" / split).mkdir(parents=True)
        (tmp / "episodes" / split).mkdir(parents=True)
        writer, part, in_file, row = None, 0, 0, 0
        split_offsets = []
        for off, length in zip(sub["offset"].to_pylist(), sub["length"].to_pylist()):
            split_offsets.append(row)
            for a in range(off, off + length, chunk_steps):
                b = min(off + length, a + chunk_steps)
                columns, dense = ds.read(a, b)
                cols = {f.name: _dense_to_arrow(dense[f.name], spec[f.name]) if f.name in dense
                        else columns[f.name] for f in storage_schema}
                table = pa.Table.from_pydict(cols, schema=storage_schema)
                if writer is None:
                    writer = pq.ParquetWriter(tmp / "steps" / split / f"part-{part:05d}.parquet",
                                              storage_schema, compression="zstd", write_page_checksum=True)
                writer.write_table(table, row_group_size=ROWS_PER_GROUP)
                in_file += table.num_rows
                row += table.num_rows
                bar.update(table.num_rows)
                if in_file >= FILE_ROWS:
                    writer.close()
                    writer, part, in_file = None, part + 1, 0
        if writer is not None:
            writer.close()
        if row == 0:  # keep the split loadable: an empty file with the schema
            pq.write_table(storage_schema.empty_table(), tmp / "steps" / split / "part-00000.parquet")
        eps = sub.append_column("split_offset", pa.array(split_offsets, pa.int64())).cast(ep_out_schema)
        pq.write_table(eps, tmp / "episodes" / split / "part-00000.parquet", compression="zstd")
        rows_written[split] = row
    bar.close()
    manifest = json.loads(json.dumps(ds.manifest))
    manifest["export"] = {"tool": "ldd", "version": __version__, "splits": rows_written,
                          "layout": "hf-parquet-1"}
    manifest["label_sets"] = labels.write_export(ds, tmp, splits)
    atomic_write_json(tmp / EXPORT_MANIFEST, manifest)
    (tmp / "README.md").write_text(dataset_card(manifest, splits, rows_written, tmp), encoding="utf-8")
    if out.exists():
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)
    return rows_written


def resolve_repo(repo_id: str, revision: str | None = None) -> Path:
    """A Hub dataset repo id -> a local snapshot folder (the cache; honours HF_HUB_OFFLINE). Every
    failure is one DatasetError line that says a Hub repo id was tried, and why it failed."""
    if not REPO_ID_RE.match(repo_id):
        raise DatasetError(f"{repo_id}: no such dataset directory (and not a Hub repo id 'owner/name')")
    from huggingface_hub import snapshot_download  # only for repo ids (~0.4 s to import)
    try:
        return Path(snapshot_download(repo_id=repo_id, repo_type="dataset", revision=revision))
    except Exception as e:  # offline without cache, not found, no network: all mean "cannot open"
        offline = os.environ.get("HF_HUB_OFFLINE", "0") not in ("0", "", "false", "False")
        how = ("is not in the local Hugging Face cache (HF_HUB_OFFLINE is set)" if offline
               else "could not be fetched")
        raise DatasetError(f"{repo_id}: not a local dataset, so tried as a Hub dataset repo id: it {how}: "
                           f"{_first_line(e)} (a local path? start it with ./)") from None


def _first_line(e: BaseException, limit: int = 200) -> str:
    """The exception's type and the first line of its message (Hub errors run to a paragraph)."""
    text = next((ln.strip() for ln in str(e).splitlines() if ln.strip()), "")
    text = text if len(text) <= limit else text[:limit - 3] + "..."
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def _read_group(pf: pq.ParquetFile, path: Path, g: int) -> pa.Table:
    try:
        return pf.read_row_group(g)
    except (OSError, pa.ArrowException) as e:
        raise DatasetError(f"{path}: unreadable row group {g} ({e})") from None


class HubDataset(Dataset):
    """An exported folder (local, or a Hub snapshot in the cache), read with pyarrow.

    It offers ``Dataset``'s public methods. Of the fast-reading ones it keeps the base's
    fallbacks: ``direct_reads`` and ``decodes_ahead`` are False (every read goes through Arrow
    row groups), ``set_chunk_cache`` is ignored (its cache is of row groups, ``cache_groups``),
    ``decode_ahead`` does nothing and ``set_decode_threads`` refuses more than 0.
    """

    def __init__(self, path: str | Path, cache_groups: int = 8):
        self.root = Path(path)
        self.manifest = read_json(self.root / EXPORT_MANIFEST)
        self.fields = [FieldSpec.from_json(f) for f in self.manifest["fields"]]
        self._groups = LRU(cache_groups)  # (split, file, row group) -> table

    def __repr__(self) -> str:
        return f"HubDataset({str(self.root)!r}, episodes={self.num_episodes}, steps={self.num_steps})"

    def _files(self, sub: str, split: str) -> list[Path]:
        bad = split_problem(split)
        if bad:  # the same rule as the exporter's: a crafted name must not lead out of the folder
            raise DatasetError(f"{self.root / EXPORT_MANIFEST}: {bad}")
        files = sorted((self.root / sub / split).glob("*.parquet"))
        if not files:
            raise DatasetError(f"{self.root / sub / split}: no Parquet files")
        return files

    @cached_property
    def episodes(self) -> pa.Table:
        splits = list(self.manifest.get("export", {}).get("splits", {})) or self.manifest["splits"]
        parts = []
        for s in splits:
            for f in self._files("episodes", s):
                try:
                    parts.append(pq.read_table(f))
                except (OSError, pa.ArrowException) as e:
                    raise DatasetError(f"{f}: unreadable Parquet ({e})") from None
        if parts:
            t = pa.concat_tables(parts)
        else:
            t = episode_schema().append(pa.field("split_offset", pa.int64())).empty_table()
        return t.sort_by("offset") if t.num_rows else t

    @cached_property
    def _layout(self) -> dict[str, list[tuple[int, Path, pq.ParquetFile, list[int]]]]:
        """Per split: (first row, path, file, first row of each row group)."""
        out = {}
        for s in dict.fromkeys(self.episodes["split"].to_pylist()):
            files, row = [], 0
            for p in self._files("steps", s):
                try:
                    pf = pq.ParquetFile(p)
                except (OSError, pa.ArrowException) as e:
                    raise DatasetError(f"{p}: unreadable Parquet ({e})") from None
                starts, r = [], row
                for g in range(pf.num_row_groups):
                    starts.append(r)
                    r += pf.metadata.row_group(g).num_rows
                files.append((row, p, pf, starts))
                row = r
            out[s] = files
        return out

    def _rows(self, split: str, a: int, b: int, names: list[str]) -> pa.Table:
        files = self._layout[split]
        pieces = []
        fi = max(0, bisect.bisect_right([f[0] for f in files], a) - 1)
        while a < b:
            first, path, pf, starts = files[fi]
            g = max(0, bisect.bisect_right(starts, a) - 1)
            while g < len(starts) and a < b:
                t = self._groups.get((split, fi, g), partial(_read_group, pf, path, g))
                lo = a - starts[g]
                hi = min(b - starts[g], t.num_rows)
                pieces.append(t.slice(lo, hi - lo).select(names))
                a = starts[g] + hi
                g += 1
            fi += 1
        return pa.concat_tables(pieces)

    def read(self, start: int, stop: int, fields: Iterable[str] | None = None):
        self._check_range(start, stop)
        dense, cols = self._select(fields)
        names = self._column_names(cols)
        ids, offs, lens, _ = self._index
        ep = self.episodes
        splits = ep["split"].to_pylist()
        soffs = ep["split_offset"].to_pylist()
        runs: list[list] = []  # [split, first row, end row]: consecutive episodes of a split merge
        i = max(0, bisect.bisect_right(offs, start) - 1)
        pos = start
        while pos < stop:
            a, b = pos - offs[i], min(stop, offs[i] + lens[i]) - offs[i]
            r0, r1 = soffs[i] + a, soffs[i] + b
            if runs and runs[-1][0] == splits[i] and runs[-1][2] == r0:
                runs[-1][2] = r1
            else:
                runs.append([splits[i], r0, r1])
            pos = offs[i] + b
            i += 1
        schema = step_schema(self.fields)
        tables = [self._rows(s, a, b, names + [f.name for f in dense]) for s, a, b in runs]
        table = pa.concat_tables(tables) if tables else None
        if table is None:
            return (schema.empty_table().select(names),
                    {f.name: np.zeros((0, *f.shape), f.np_dtype) for f in dense})
        out = {f.name: _arrow_to_dense(table[f.name], f) for f in dense}
        return table.select(names).cast(pa.schema([schema.field(n) for n in names])), out
