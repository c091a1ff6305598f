"""Dataset statistics for `ldd-data stats`: read from the manifest, never by rescanning steps."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .format.dataset import Dataset
from .label import label_sets_stats
from .sources.tty import terminal_sizes


def _bytes_on_disk(ds: Dataset) -> dict[str, int]:
    root = Path(getattr(ds, "root", "."))
    out = {"total": 0, "parquet": 0, "zarr": 0, "other": 0}
    for p in root.rglob("*"):
        if p.is_file() and not p.name.startswith("."):
            n = p.stat().st_size
            out["total"] += n
            rel = p.relative_to(root).as_posix()
            out["zarr" if ".zarr/" in rel else "parquet" if rel.endswith(".parquet") else "other"] += n
    return out


def length_distribution(lengths: np.ndarray) -> dict[str, Any]:
    if lengths.size == 0:
        return {"count": 0}
    q = np.percentile(lengths, [10, 50, 90, 99])
    # log-spaced bins from the shortest episode to one past the longest: [from, to) each
    lo, hi = max(int(lengths.min()), 1), int(lengths.max())
    edges = np.unique(np.round(np.geomspace(lo, hi + 1, 9)).astype(np.int64))
    hist, edges = np.histogram(lengths, bins=edges)
    return {"count": int(lengths.size), "min": int(lengths.min()), "max": int(lengths.max()),
            "mean": float(lengths.mean()), "p10": float(q[0]), "median": float(q[1]), "p90": float(q[2]),
            "p99": float(q[3]),
            "histogram": [{"from": int(a), "to": int(b), "episodes": int(c)}
                          for a, b, c in zip(edges[:-1], edges[1:], hist)]}


def dataset_stats(ds: Dataset) -> dict[str, Any]:
    m = ds.manifest
    lengths = ds.episodes["length"].to_numpy()
    return {
        "name": m["name"], "format_version": m["format_version"],
        "episodes": m["counts"]["episodes"], "steps": m["counts"]["steps"],
        "splits": m["counts"]["splits"], "sources": m["counts"]["sources"],
        "episode_length": length_distribution(lengths),
        "fields": m["stats"].get("steps", {}), "episode_fields": m["stats"].get("episodes", {}),
        "source_files": len(m["sources"]), "bytes_on_disk": _bytes_on_disk(ds),
        "label_sets": label_sets_stats(ds),
        "terminal_sizes": terminal_sizes(ds.episodes),  # recordings: episodes per inferred terminal size
    }


def plural(n: int, word: str) -> str:
    """``1 episode``, ``2 episodes``."""
    return f"{n} {word}{'' if n == 1 else 's'}"


def _symbol(v: int, spec_name: str) -> str:
    if "char" in spec_name and 32 <= v < 127:
        return repr(chr(v))
    return str(v)


def format_stats(s: dict[str, Any], top: int = 10) -> str:
    L = [f"dataset {s['name']} (format {s['format_version']}): {plural(s['episodes'], 'episode')}, "
         f"{plural(s['steps'], 'step')}, {plural(s['source_files'], 'source file')},"
         f" {s['bytes_on_disk']['total'] / 1e6:.2f} MB on disk "
         f"(parquet {s['bytes_on_disk']['parquet'] / 1e6:.2f}, zarr {s['bytes_on_disk']['zarr'] / 1e6:.2f})"]
    for key in ("splits", "sources"):
        L.append(f"{key}:")
        for k, v in sorted(s[key].items()):
            L.append(f"  {k:<32} {plural(v['episodes'], 'episode'):>18} {plural(v['steps'], 'step'):>18}")
    if s.get("terminal_sizes"):
        L.append("terminal sizes: " + ", ".join(f"{k} ({plural(n, 'episode')})"
                                                for k, n in s["terminal_sizes"].items()))
    el = s["episode_length"]
    if el.get("count"):
        L.append(f"episode length: min {el['min']}  p10 {el['p10']:.0f}  median {el['median']:.0f}  "
                 f"mean {el['mean']:.1f}  p90 {el['p90']:.0f}  p99 {el['p99']:.0f}  max {el['max']}")
        for h in (h for h in el["histogram"] if h["episodes"]):
            L.append(f"  [{h['from']:>7}, {h['to']:>7})  {plural(h['episodes'], 'episode')}")
    for name, ls in s.get("label_sets", {}).items():
        conf = f"{ls['mean_confidence']:.3f}" if ls.get("mean_confidence") is not None else "-"
        cover = "" if ls["shards"] is None else f", {ls['shards']} of {ls['of']} shards"
        L.append(f"label set {name}: {ls['labelled_steps']} steps labelled{cover}"
                 f"{'' if ls['complete'] else ' (incomplete)'}, mean confidence {conf}, model "
                 f"{ls['model'].get('kind', '?')} {str(ls['model'].get('sha256', ''))[:12]}")
    for scope in ("fields", "episode_fields"):
        L.append("step fields:" if scope == "fields" else "episode fields:")
        for name, f in s[scope].items():
            if f["type"] == "text":
                tops = ", ".join(f"{t}:{c}" for t, c in f["top_tokens"][:top])
                L.append(f"  {name:<16} text  non-empty {f['nonempty_fraction']:.1%} of {f['count']}  "
                         f"tokens {f['tokens']}  vocab {f['vocab_size']}  top: {tops}")
            else:
                if not f["count"]:
                    L.append(f"  {name:<16} all null ({f['nulls']})")
                    continue
                line = (f"  {name:<16} num   n {f['count']}  null {f['nulls']}  min {f['min']:g}  "
                        f"max {f['max']:g}  mean {f['mean']:.4g}  std {f['std']:.4g}")
                L.append(line)
                if f.get("histogram"):
                    h = sorted(f["histogram"].items(), key=lambda kv: -kv[1])
                    total = sum(c for _, c in h)
                    L.append(f"  {'':<16} {len(h)} distinct values; top: " + ", ".join(
                        f"{_symbol(int(v), name)} {c / total:.1%}" for v, c in h[:top]))
    return "\n".join(L)
