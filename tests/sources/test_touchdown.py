"""Touchdown: the real street graph, routes walked on it, broken routes reported, captions, resume, export."""
import json
import math
import time
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest

import ldd_data
from ldd_data.hub import export_hf
from ldd_data.sources.touchdown import (CLASS_NAMES, REPORT, GraphError, TouchdownGraph, caption,
                                        facing_column, ingest_touchdown, split_from_name, view_window)
from ldd_data.sources.touchdown.views import describe_part
from ldd_data.validate import validate

GRAPH = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "touchdown"
TEXTS = ["Turn so the café «Zürich» is on your left and go straight — past the 🚕 stand.",
         "Geh geradeaus bis zur Ampel, dann rechts. 日本語の看板が見えたら止まって。",
         "Head toward the naïve mural; Touchdown sits on the façade's fire hydrant ✔."]
SKY, BUILDING, ROAD, CAR, PERSON = 10, 2, 0, 13, 11


@pytest.fixture(scope="module")
def graph():
    if not (GRAPH / "nodes.txt").exists():
        pytest.skip(f"the Touchdown graph is not at {GRAPH} (nodes.txt, links.txt)")
    t0 = time.perf_counter()
    g = TouchdownGraph.load(GRAPH)
    g.load_seconds = time.perf_counter() - t0
    return g


def walk(g: TouchdownGraph, rng: np.random.Generator, n: int, used: set | None = None) -> list[str]:
    """A self-avoiding random walk of n panoramas following links (restarts when stuck)."""
    while True:
        p = g.panoids[int(rng.integers(len(g)))]
        if used is not None and p in used:
            continue
        path, seen = [p], {p}
        while len(path) < n:
            nxt = [q for q in g.neighbours(path[-1]) if q not in seen and (used is None or q not in used)]
            if not nxt:
                break
            path.append(nxt[int(rng.integers(len(nxt)))])
            seen.add(path[-1])
        if len(path) == n:
            if used is not None:
                used.update(path)
            return path


def route(rid, pans, i=0, end_heading=None):
    return {"route_id": rid, "navigation_text": TEXTS[i % len(TEXTS)], "route_panoids": pans,
            "start_heading": 12 + i, "end_heading": 200 - i if end_heading is None else end_heading,
            "main_pano": pans[-1], "pre_pano": pans[-1], "post_pano": pans[-1],
            "td_location_text": f"Touchdown is on the red awning nº{i} ☂.",
            "pre_static_center": '{"x": 0.25, "y": 0.5}', "main_static_center": '{"x": 0.61, "y": 0.42}',
            "post_static_center": '{"x": 0.7, "y": 0.3}', "full_text": "…", "weather": "sunny ☀"}


def write_jsonl(path: Path, rows) -> Path:
    path.write_text("".join((r if isinstance(r, str) else json.dumps(r, ensure_ascii=False)) + "\n"
                            for r in rows),
                    encoding="utf-8")
    return path


# ----------------------------------------------------------------------------------------- graph
def test_real_graph_loads_fast_and_answers(graph):
    g = graph
    assert (len(g), g.num_links) == (29641, 61319) and g.load_seconds < 5
    # the first lines of nodes.txt / links.txt
    a, b, c = "HgFMRzAguxKiBHkwCQ_TgQ", "dRcwDM5CITnKzxelOixO2Q", "AGwvReblmTW0nwYN1uuyjA"
    assert g.node(a).yaw == 117 and (g.node(a).lat, g.node(a).lng) == (40.742253, -73.991273)
    assert g.neighbours(a) == {c: 118.0, b: 297.0}
    assert g.heading(a, b) == 297.0 and g.heading(a, c) == 118.0
    assert g.distance(a, a) == 0 and g.distance(a, b) == 1 and g.distance(b, c) == 2
    # metres: an independent small-distance approximation (equirectangular) agrees to 0.1%
    la, lb = g.node(a), g.node(b)
    dy = math.radians(lb.lat - la.lat) * 6371008.8
    dx = math.radians(lb.lng - la.lng) * 6371008.8 * math.cos(math.radians((la.lat + lb.lat) / 2))
    assert g.distance(a, b, "metres") == pytest.approx(math.hypot(dx, dy), rel=1e-3)
    assert 5 < g.distance(a, b, "metres") < 20
    with pytest.raises(GraphError, match="unknown panorama"):
        g.distance("nope", a)
    with pytest.raises(GraphError, match="no link"):
        g.heading(b, c)


def test_shortest_paths_on_walks_are_consistent(graph):
    g, rng = graph, np.random.default_rng(1)
    for _ in range(5):
        pans = walk(g, rng, 30)
        s, t = pans[0], pans[-1]
        hops, metres = g.distance(s, t), g.distance(s, t, "metres")
        walked = sum(g.link_metres(x, y) for x, y in pairwise(pans))
        assert 0 < hops <= 29 and 0 < metres <= walked + 1e-6
        for metric, d in (("hops", hops), ("metres", metres)):
            sp = g.shortest_path(s, t, metric)
            assert sp[0] == s and sp[-1] == t and all(g.linked(x, y) for x, y in pairwise(sp))
            cost = len(sp) - 1 if metric == "hops" else sum(g.link_metres(x, y) for x, y in pairwise(sp))
            assert cost == pytest.approx(d)
    assert g.distances_to(t) is g.distances_to(t)  # cached
    d = g.distances_to(t)
    assert d[g.index[t]] == 0 and np.isfinite(d).sum() > 29000


def test_array_bfs_and_astar_equal_the_plain_searches(graph):
    """The level-by-level BFS equals a queue BFS over the in-links, and the single-pair A* in metres
    equals the full Dijkstra, on the real graph."""
    from collections import deque
    g, rng = graph, np.random.default_rng(7)
    for _ in range(3):
        t = int(rng.integers(len(g)))
        ref = np.full(len(g), np.inf)
        ref[t], q = 0.0, deque([t])
        while q:
            v = q.popleft()
            for u in g._in[v]:
                if ref[u] == np.inf:
                    ref[u] = ref[v] + 1
                    q.append(u)
        np.testing.assert_array_equal(g._bfs(t), ref)
    target = g.panoids[int(rng.integers(len(g)))]
    full = g._dijkstra(g.index[target])
    for i in rng.integers(len(g), size=20):
        assert g._astar_m(int(i), g.index[target]) == pytest.approx(full[i], rel=1e-9, abs=1e-6)


def test_small_graph_exact_distances_and_direction(tmp_path):
    # a -> b -> c -> d along a meridian (0.001 deg apart), a <-> d directly is missing; e isolated.
    (tmp_path / "nodes.txt").write_text("a,0,0.000,0\nb,0,0.001,0\nc,0,0.002,0\nd,0,0.003,0\ne,0,1,1\n")
    (tmp_path / "links.txt").write_text("a,0,b\nb,0,c\nc,0,d\nd,180,c\nc,180,b\nb,180,a\na,45,c\n")
    g = TouchdownGraph.load(tmp_path)
    step = 6371008.8 * math.radians(0.001)
    assert g.distance("a", "d") == 2 and g.distance("d", "a") == 3  # a -> c is one-way
    assert g.distance("a", "d", "metres") == pytest.approx(3 * step)  # a->c is as long as a->b->c
    assert g.distance("a", "e") == math.inf and g.shortest_path("a", "e") == []
    assert g.shortest_path("a", "d") == ["a", "c", "d"]
    assert g.neighbours("a") == {"b": 0.0, "c": 45.0}
    (tmp_path / "links.txt").write_text("a,0,b\nb,x,c\n")
    with pytest.raises(GraphError, match=r"links.txt:2"):
        TouchdownGraph.load(tmp_path)


# ----------------------------------------------------------------------------------------- views
def test_heading_to_column_and_caption_template():
    assert facing_column(0, 0, 128) == 64 and facing_column(0, 90, 128) == 32
    assert facing_column(180, 0, 128) == 0 and facing_column(359.9, 0, 128) == 63
    assert facing_column(92.9, 90, 128) == 65  # 2.8125 degrees per column
    seg = np.tile(np.arange(128, dtype=np.uint8), (47, 1))
    v = view_window(seg, 180, 0)  # facing column 0: wraps around
    assert v.shape == (47, 47) and v[0, 23] == 0 and v[0, 0] == 128 - 23 and v[0, 46] == 23
    part = np.full((47, 16), 255, np.uint8)
    part[:, :6] = BUILDING          # 37.5%: lots of
    part[:, 6:8] = CAR              # 12.5%: some
    part[:10, 8] = PERSON           # 1.3%: a bit of
    part[:3, 9] = SKY               # 0.4%: not named
    assert describe_part(part) == "lots of building, some car, a bit of person"
    assert describe_part(np.full((47, 15), 255, np.uint8)) == "nothing recognised"
    many = np.repeat(np.arange(8, dtype=np.uint8), 2)[None].repeat(47, 0)  # eight classes, 12.5% each
    # at most 4, by id on ties
    assert describe_part(many) == "some road, some sidewalk, some building, some wall"
    assert len(CLASS_NAMES) == 19


# ----------------------------------------------------------------------------------------- ingest
@pytest.fixture(scope="module")
def walked(graph, tmp_path_factory):
    rng = np.random.default_rng(7)
    d = tmp_path_factory.mktemp("td")
    train = [route(f"tr{i}", walk(graph, rng, n), i) for i, n in enumerate((2, 5, 17, 40, 9))]
    dev = [route(f"dv{i}", walk(graph, rng, n), i) for i, n in enumerate((12, 1))]
    write_jsonl(d / "train.json", train)
    write_jsonl(d / "touchdown_dev.jsonl", dev)
    return d, train, dev


def test_walked_routes_ingest_validate_resume_and_export(graph, walked, tmp_path):
    datasets = pytest.importorskip("datasets")
    d, train, dev = walked
    out = tmp_path / "ds"
    r = ingest_touchdown([d / "train.json", d / "touchdown_dev.jsonl"], GRAPH, out, progress=False)
    s = r["summary"]
    n_steps = sum(len(x["route_panoids"]) for x in train + dev)
    assert ((s["routes"], s["ok"], s["failed"], s["skipped"], s["steps"])
            == (7, 7, 0, 0, n_steps) == (7, 7, 0, 0, 86))
    assert s["graph"]["sha256"] == graph.sha256 and s["graph"]["panoramas"] == 29641
    assert validate(out).ok
    ds = ldd_data.open(out)
    assert {f.name for f in ds.fields} == {"panoid", "heading", "yaw", "lat", "lng", "action"}
    assert ds.num_episodes == 7 and ds.num_steps == 86
    assert ds.manifest["counts"]["splits"] == {"train": {"episodes": 5, "steps": 73},
                                               "dev": {"episodes": 2, "steps": 13}}
    by_id = {ds.episode_info(e)["metadata"]["route_id"]: e for e in ds.episode_ids()}
    for x in train + dev:
        info, ep = ds.episode_info(by_id[x["route_id"]]), ds.episode(by_id[x["route_id"]])
        pans = x["route_panoids"]
        assert info["source"] == "touchdown" and info["split"] == ("train" if x in train else "dev")
        assert info["instruction"] == x["navigation_text"] and info["length"] == len(pans)
        assert info["licence"] == "CC-BY-4.0" and info["source_path"].endswith((".json", ".jsonl"))
        m = info["metadata"]
        assert m["td_location_text"] == x["td_location_text"] and m["main_pano"] == pans[-1]
        assert m["main_static_center"] == {"x": 0.61, "y": 0.42} and m["end_heading"] == x["end_heading"]
        assert m["weather"] == "sunny ☀" and m["ingest"]["graph_sha256"] == graph.sha256
        assert m["ingest"]["route_hops"] == len(pans) - 1
        assert list(ep["panoid"]) == pans and set(ep["action_source"]) == {"none"}
        want = [graph.heading(a, b) for a, b in pairwise(pans)] + [x["end_heading"]]
        np.testing.assert_array_equal(ep["heading"], np.array(want, np.float32))
        np.testing.assert_array_equal(ep["lat"], [graph.node(p).lat for p in pans])
        np.testing.assert_array_equal(ep["yaw"], [graph.node(p).yaw for p in pans])
    rep = json.loads((out / REPORT).read_text())
    assert [e["status"] for e in rep["sources"]] == ["ok"] * 7 and rep["sources"][0]["route_id"] == "tr0"

    again = ingest_touchdown([d / "train.json", d / "touchdown_dev.jsonl"], graph, out,
                             progress=False)["summary"]
    assert (again["ok"], again["skipped"], again["steps"]) == (0, 7, 0)
    assert ldd_data.open(out).num_steps == 86

    rows = export_hf(ldd_data.open(out), tmp_path / "hf")
    assert rows == {"train": 73, "dev": 13}
    loaded = datasets.load_dataset(str(tmp_path / "hf"))
    assert {k: v.num_rows for k, v in loaded.items()} == {"train": 73, "dev": 13}
    assert loaded["train"][0]["panoid"] == train[0]["route_panoids"][0]


def test_broken_routes_are_reported_and_the_rest_kept(graph, tmp_path):
    rng = np.random.default_rng(3)
    good = route("good", walk(graph, rng, 6))
    gap = walk(graph, rng, 6)
    far = next(p for p in graph.panoids if not graph.linked(gap[2], p) and p not in gap)
    gap[3] = far
    unknown = walk(graph, rng, 4)
    unknown[2] = "NOT_A_PANO_ünï"
    lines = [route("gap", gap), good, route("unknown", unknown), '{"route_id": "cut", "navigation_text": "go',
             "[1, 2]", {"route_id": "nopath", "navigation_text": "x"}, "",
             route("good2", walk(graph, rng, 3))]
    f = write_jsonl(tmp_path / "test.json", lines)
    other = write_jsonl(tmp_path / "routes.json", [route("nosplit", walk(graph, rng, 3))])
    r = ingest_touchdown([f, other, tmp_path / "missing_train.json"], graph, tmp_path / "ds", progress=False)
    s = r["summary"]
    assert (s["ok"], s["failed"], s["steps"]) == (2, 7, 9)
    by = {(e.get("route_id"), e.get("line")): e for e in r["sources"]}
    assert by[("gap", 1)]["status"] == "failed"
    assert f"no link from {gap[2]} to {far} (steps 2 and 3)" in by[("gap", 1)]["error"]
    assert str(f) in by[("gap", 1)]["error"] and "route gap" in by[("gap", 1)]["error"]
    assert "unknown panorama NOT_A_PANO_ünï at step 2" in by[("unknown", 3)]["error"]
    assert by[(None, 4)]["error"].startswith(f"{f}:4: malformed JSON")
    assert "a route is a JSON object, got list" in by[(None, 5)]["error"]
    assert "missing key(s) route_panoids" in by[("nopath", 6)]["error"]
    assert by[("good", 2)]["status"] == by[("good2", 8)]["status"] == "ok"  # line numbers count blank lines
    files = {e["source"]: e for e in r["sources"] if "line" not in e}
    assert "cannot tell the split" in files[str(other)]["error"]
    assert "unreadable" in files[str(tmp_path / "missing_train.json")]["error"]
    ds = ldd_data.open(tmp_path / "ds")
    assert ds.num_episodes == 2 and ds.episodes["split"].to_pylist() == ["test", "test"]
    assert validate(tmp_path / "ds").ok
    # an explicit split takes any file name; the broken routes fail again, nothing is duplicated
    r2 = ingest_touchdown([f, other], graph, tmp_path / "ds", split="dev", progress=False)["summary"]
    assert (r2["ok"], r2["skipped"], r2["failed"]) == (1, 2, 5)
    assert ldd_data.open(tmp_path / "ds").num_episodes == 3


def test_split_from_file_names():
    assert [split_from_name(n) for n in ("train.json", "dev.json", "test.json", "td_Dev.jsonl",
                                         "x/train_v2.json", "routes.json", "train_dev.json")] == \
        ["train", "dev", "test", "dev", "train", None, None]


# ----------------------------------------------------------------------------------------- segmentation
LEFT = "On your left: lots of sky, lots of building."
AHEAD = "Straight ahead: lots of road, some car."
RIGHT_EMPTY = "On your right: nothing recognised."


def _scene(mirror: bool) -> np.ndarray:
    """A 47x47 view with a known caption: sky over buildings | road with a car | unlabelled (or mirrored)."""
    v = np.full((47, 47), 255, np.uint8)
    v[:24, :16], v[24:, :16] = SKY, BUILDING
    v[:, 16:31] = ROAD
    v[:, 20:22] = CAR
    v[5, 25] = PERSON  # one pixel, under 1%: not named
    return v[:, ::-1].copy() if mirror else v


def _expected(mirror: bool) -> str:
    if not mirror:
        return f"{LEFT} {AHEAD} {RIGHT_EMPTY}"
    return f"On your left: nothing recognised. {AHEAD} {LEFT.replace('On your left', 'On your right')}"


def test_segmentation_views_and_captions(graph, tmp_path):
    datasets = pytest.importorskip("datasets")
    rng = np.random.default_rng(11)
    used: set = set()
    routes = [route(f"seg{i}", walk(graph, rng, n, used), i, end_heading=33.3 * i)
              for i, n in enumerate((7, 4, 1))]
    maps, expected, views = {}, {}, {}
    for x in routes:
        pans = x["route_panoids"]
        heads = [graph.heading(a, b) for a, b in pairwise(pans)] + [x["end_heading"]]
        for t, (p, h) in enumerate(zip(pans, heads)):
            full = np.full((47, 128), 8, np.uint8)  # vegetation outside the view
            # the columns of the view facing h: 2.8125 degrees each, centre column facing the yaw
            centre = int(((h - graph.node(p).yaw) % 360) // 2.8125 + 64) % 128
            full[:, (np.arange(47) - 23 + centre) % 128] = _scene(t % 2 == 1)
            maps[p] = full
            expected[p], views[p] = _expected(t % 2 == 1), _scene(t % 2 == 1)
    lacking = route("lacking", walk(graph, rng, 3, used))
    f = write_jsonl(tmp_path / "dev.json", routes + [lacking])
    np.savez_compressed(tmp_path / "maj_ds_a10.npz", **maps)
    out = tmp_path / "ds"
    r = ingest_touchdown([f], graph, out, segmentation=tmp_path / "maj_ds_a10.npz", progress=False)
    s = r["summary"]
    assert (s["ok"], s["failed"], s["steps"]) == (3, 1, 12) and s["segmentation"]["shape"] == [47, 128]
    bad = r["sources"][-1]
    assert bad["route_id"] == "lacking"
    assert f"no segmentation map for panorama {lacking['route_panoids'][0]}" in bad["error"]
    assert validate(out).ok
    ds = ldd_data.open(out)
    spec = {f.name: f for f in ds.fields}
    assert spec["caption"].kind == "text" and spec["segmentation"].shape == (47, 47)
    for e in ds.episode_ids():
        ep = ds.episode(e)
        assert ep["caption"] == [expected[p] for p in ep["panoid"]]
        np.testing.assert_array_equal(ep["segmentation"], np.stack([views[p] for p in ep["panoid"]]))
    assert caption(views[routes[0]["route_panoids"][0]]) == f"{LEFT} {AHEAD} {RIGHT_EMPTY}"
    # resume with the same maps: every route already in is skipped, the one lacking a map fails again
    again = ingest_touchdown([f], graph, out, segmentation=tmp_path / "maj_ds_a10.npz",
                             progress=False)["summary"]
    assert (again["ok"], again["skipped"], again["failed"]) == (0, 3, 1)
    rows = export_hf(ldd_data.open(out), tmp_path / "hf")
    loaded = datasets.load_dataset(str(tmp_path / "hf"))
    assert rows == {"dev": 12} and loaded["dev"].num_rows == 12
    row = loaded["dev"][0]
    assert row["caption"] == _expected(False) and np.array(row["segmentation"]).shape == (47, 47)
