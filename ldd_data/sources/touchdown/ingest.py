"""Ingest Touchdown navigation routes (official JSON-lines files) into a dataset.

Why: Touchdown's human demonstrations are action-free paths of Street View panoramas with a
natural-language instruction; LDD pretrains its dynamics model on them. Each route becomes one
episode: a step per panorama with the heading the follower takes there (from the graph's links),
optionally the segmentation view facing that heading and its caption (docs/touchdown.md).

Every route is one source, keyed by the sha256 of its canonical JSON plus the graph's identity (and
the segmentation file's, when given), so a rerun skips routes already in. A route that names an
unknown panorama, or steps between panoramas that are not linked, is reported and skipped; so is a
line that is not a JSON object. Everything lands in ``DATASET/ingest-report.json``.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import re
import time
from collections.abc import Iterable
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np

from ...format.schema import FieldSpec, Provenance, split_problem
from ...format.writer import TrajectoryWriter
from ..report import IngestReport, is_write_error, stopped
from .graph import GraphError, TouchdownGraph
from .views import WINDOW, SegmentationMaps, caption, view_window

CONVERTER = "ldd.touchdown"
CONVERTER_VERSION = "1"
LICENCE = "CC-BY-4.0"  # the Touchdown repository (routes and graph); panorama imagery is not included
SOURCE = "touchdown"
REQUIRED = ("route_id", "navigation_text", "route_panoids")
SPLITS = ("train", "dev", "test")

BASE_FIELDS = [
    FieldSpec("panoid", "string", (), "text", "Street View panorama id of the step"),
    FieldSpec("heading", "float32", (), "scalar",
              "compass heading (degrees clockwise from north) faced at the step: the graph link's "
              "heading to the next panorama; the route's end_heading at the last step"),
    FieldSpec("yaw", "float32", (), "scalar", "compass heading of the panorama's centre column (nodes.txt)"),
    FieldSpec("lat", "float64", (), "scalar", "latitude of the panorama, degrees"),
    FieldSpec("lng", "float64", (), "scalar", "longitude of the panorama, degrees"),
]


def touchdown_fields(segmentation_rows: int | None = None) -> list[FieldSpec]:
    """The fields of a Touchdown dataset; with segmentation maps of ``segmentation_rows`` rows, also
    the caption (text) and the dense view (the ``no-desc`` ablation drops ``caption``)."""
    fields = list(BASE_FIELDS)
    if segmentation_rows is not None:
        fields += [
            FieldSpec("caption", "string", (), "text",
                      "templated description of the classes on the left, ahead and on the right of the view"),
            FieldSpec("segmentation", "uint8", (int(segmentation_rows), WINDOW), "grid",
                      f"segmentation class ids (Cityscapes train ids) of the {WINDOW} panorama columns "
                      f"centred on the heading"),
        ]
    return fields


def split_from_name(path: str | os.PathLike) -> str | None:
    """``train.json`` -> ``train``; also ``touchdown_dev.jsonl``; ``None`` when no split is named."""
    words = re.split(r"[^a-z0-9]+", Path(path).name.lower())
    found = [s for s in SPLITS if s in words]
    return found[0] if len(found) == 1 else None


def canonical_json(obj: Any) -> bytes:
    return json.dumps(obj, sort_keys=True, ensure_ascii=False, separators=(",", ":")).encode("utf-8")


def route_key(route: dict[str, Any], graph_sha: str, segmentation_sha: str | None = None) -> str:
    """The source key of a route: its canonical JSON, the graph's identity and the maps' identity."""
    h = hashlib.sha256(canonical_json(route))
    h.update(b"\ngraph " + (graph_sha or "").encode())
    if segmentation_sha:
        h.update(b"\nsegmentation " + segmentation_sha.encode())
    return h.hexdigest()


class RouteError(ValueError):
    """A route that does not fit the graph (or the maps); it is reported and skipped."""


def _number(v: Any, name: str) -> float | None:
    if v is None or v == "":
        return None
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise RouteError(f"{name} {v!r} is not a number") from None
    if not math.isfinite(x):
        raise RouteError(f"{name} {v!r} is not finite")
    return x % 360.0


def _maybe_json(v: Any) -> Any:
    """Touchdown stores the static centres as JSON text ('{"x": 0.5, "y": 0.6}'); parse those."""
    if isinstance(v, str) and v.strip().startswith(("{", "[")):
        try:
            return json.loads(v)
        except json.JSONDecodeError:
            return v
    return v


def route_steps(route: dict[str, Any], graph: TouchdownGraph,
                maps: SegmentationMaps | None = None) -> dict[str, Any]:
    """Validate one route against the graph and build its steps (raises RouteError)."""
    missing = [k for k in REQUIRED if k not in route]
    if missing:
        raise RouteError(f"missing key(s) {', '.join(missing)}")
    pans = route["route_panoids"]
    if not isinstance(pans, list) or not pans or not all(isinstance(p, str) for p in pans):
        raise RouteError("route_panoids must be a non-empty list of panorama ids")
    if not isinstance(route["navigation_text"], str):
        raise RouteError("navigation_text must be a string")
    for t, p in enumerate(pans):
        if p not in graph:
            raise RouteError(f"unknown panorama {p} at step {t}")
    headings = []
    for t in range(len(pans) - 1):
        if not graph.linked(pans[t], pans[t + 1]):
            raise RouteError(f"no link from {pans[t]} to {pans[t + 1]} (steps {t} and {t + 1})")
        headings.append(graph.heading(pans[t], pans[t + 1]))
    end = _number(route.get("end_heading"), "end_heading")
    start = _number(route.get("start_heading"), "start_heading")
    last = end if end is not None else (headings[-1] if headings else start)
    headings.append(np.nan if last is None else last)
    idx = [graph.index[p] for p in pans]
    heading = np.ma.masked_invalid(np.array(headings, dtype=np.float32))
    steps: dict[str, Any] = {
        "panoid": list(pans), "heading": heading,
        "yaw": graph.yaw[idx].astype(np.float32), "lat": graph.lat[idx], "lng": graph.lng[idx],
        "action_source": "none",
    }
    if maps is not None:
        if np.ma.is_masked(heading):
            raise RouteError("no heading at the last step (no end_heading, start_heading or link) "
                             "to face a view")
        views, caps = [], []
        for t, p in enumerate(pans):
            try:
                seg = maps.get(p)
            except (KeyError, ValueError) as e:
                raise RouteError(str(e).strip("'\"")) from None
            v = view_window(seg, float(headings[t]), float(graph.yaw[idx[t]]))
            views.append(v)
            caps.append(caption(v))
        steps["segmentation"] = np.stack(views)
        steps["caption"] = caps
    return steps


def _metadata(route: dict[str, Any], graph: TouchdownGraph, file: str, line: int) -> dict[str, Any]:
    meta = {k: _maybe_json(v) for k, v in route.items() if k not in ("navigation_text", "route_panoids")}
    pans = route["route_panoids"]
    metres = sum(graph.link_metres(a, b) for a, b in pairwise(pans))
    meta["ingest"] = {"file": file, "line": line, "graph_sha256": graph.sha256,
                      "goal_panoid": pans[-1], "route_hops": len(pans) - 1, "route_metres": round(metres, 3)}
    return meta


def _read_lines(path: Path) -> list[tuple[int, str]]:
    with open(path, encoding="utf-8", errors="strict") as f:
        return [(no, line) for no, line in enumerate(f, 1) if line.strip()]


def ingest_touchdown(paths: Iterable[str | os.PathLike], graph_dir: str | os.PathLike | TouchdownGraph,
                     out: str | os.PathLike, segmentation: str | os.PathLike | None = None,
                     split: str | None = None, progress: bool = True, codec: str = "blosc",
                     allow_empty: bool = False) -> IngestReport:
    """Ingest every route of the JSON-lines files ``paths`` into dataset ``out``; returns the report
    (also written to ``out/ingest-report.json``). ``graph_dir``: the directory of ``nodes.txt`` and
    ``links.txt`` (or a loaded TouchdownGraph). ``split``: for all files; default from each file name.
    ``codec``: of the dense arrays' chunks, "blosc" or "zstd" (smaller, slower to read).
    A file with no route in it gets an ``ignored`` entry and a warning, and fails the run unless
    ``allow_empty``."""
    from tqdm import tqdm

    t0 = time.perf_counter()
    out = Path(out)
    if split is not None and split_problem(split):
        raise ValueError(split_problem(split))
    graph = graph_dir if isinstance(graph_dir, TouchdownGraph) else TouchdownGraph.load(graph_dir)
    maps = SegmentationMaps(segmentation) if segmentation is not None else None
    fields = touchdown_fields(maps.shape[0] if maps is not None else None)

    entries: list[dict[str, Any]] = []
    empty: list[str] = []
    files: list[tuple[Path, str, list[tuple[int, str]]]] = []
    for p in map(Path, paths):
        sp = split or split_from_name(p)
        if sp is None:
            entries.append({"source": str(p), "status": "failed", "steps": 0,
                            "error": f"{p}: cannot tell the split (train/dev/test) from the file name; "
                                     "give split"})
            continue
        try:
            if not p.is_file():
                raise OSError(0, "not a regular file")
            files.append((p, sp, _read_lines(p)))
            if not files[-1][2]:
                entries.append({"source": str(p), "status": "ignored", "steps": 0,
                                "reason": "no routes in the file"})
                empty.append(str(p))
        except (OSError, UnicodeDecodeError) as e:
            entries.append({"source": str(p), "status": "failed", "steps": 0,
                            "error": f"{p}: unreadable ({getattr(e, 'strerror', None) or e})"})

    out.mkdir(parents=True, exist_ok=True)
    bar = tqdm(total=sum(len(x[2]) for x in files), desc="ingest touchdown", unit="route",
               disable=not progress)
    def make_report() -> IngestReport:
        found = {"files": len(files), "routes": sum(len(x[2]) for x in files)}
        details = {
            "graph": {"path": graph.path, "sha256": graph.sha256, "panoramas": len(graph),
                      "links": graph.num_links},
            "segmentation": None if maps is None else {"path": str(maps.path), "sha256": maps.sha256,
                                                       "maps": len(maps), "shape": list(maps.shape)}}
        return IngestReport(found, "steps", entries, [], time.perf_counter() - t0, details, empty=empty,
                            allow_empty=allow_empty)

    try:
        with TrajectoryWriter(out, fields=fields, name=out.name, codec=codec) as w:
            for path, sp, lines in files:
                for no, line in lines:
                    entries.append(_convert(w, path, no, line, sp, graph, maps))
                    bar.update(1)
    except OSError as e:  # disk full, read-only: nothing staged is left behind, the report says so
        raise stopped(out, make_report(), e) from None
    finally:
        bar.close()
        if maps is not None:
            maps.close()
    return make_report().write(out)


def _convert(w: TrajectoryWriter, path: Path, no: int, line: str, split: str, graph: TouchdownGraph,
             maps: SegmentationMaps | None) -> dict[str, Any]:
    """One line into the writer; returns its report entry (never raises for bad input)."""
    entry: dict[str, Any] = {"source": str(path), "line": no}
    try:
        route = json.loads(line)
    except json.JSONDecodeError as e:
        why = e.msg.removesuffix(" at")
        return {**entry, "status": "failed", "steps": 0,
                "error": f"{path}:{no}: malformed JSON ({why} at column {e.colno})"}
    if not isinstance(route, dict):
        return {**entry, "status": "failed", "steps": 0,
                "error": f"{path}:{no}: a route is a JSON object, got {type(route).__name__}"}
    rid = route.get("route_id")
    entry["route_id"] = rid
    key = route_key(route, graph.sha256, maps.sha256 if maps is not None else None)
    entry["sha256"] = key
    if w.has_source(key):
        return {**entry, "status": "skipped", "steps": 0}
    try:
        steps = route_steps(route, graph, maps)
        meta = _metadata(route, graph, str(path), no)
        with w.source(key, path=str(path), converter=CONVERTER, converter_version=CONVERTER_VERSION,
                      licence=LICENCE, line=no, route_id=rid):
            h = w.begin_episode(SOURCE, split, instruction=route["navigation_text"],
                                provenance=Provenance(str(path), key, CONVERTER, CONVERTER_VERSION, LICENCE),
                                metadata=meta)
            h.append(steps)
            h.finish()
    except (RouteError, GraphError) as e:
        return {**entry, "status": "failed", "steps": 0, "error": f"{path}:{no}: route {rid}: {e}"}
    except Exception as e:  # noqa: BLE001 - one bad route must not stop the others
        if is_write_error(e):
            raise  # the disk is full (or read-only): no later route would fare better
        return {**entry, "status": "failed", "steps": 0,
                "error": f"{path}:{no}: route {rid}: {type(e).__name__}: {e}"}
    return {**entry, "status": "ok", "steps": len(steps["panoid"])}
