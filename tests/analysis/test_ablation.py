"""pipelines/ablation.py --env touchdown at the smallest size on synthetic segmentation maps in the real
format over the real street graph: the routes ingested with their views, the full model and no-desc
(--drop caption) pretrained on the train routes and scored on the dev routes, the table; a rerun that
runs nothing; and one-line errors when the maps or the routes are missing. (The NetHack table is
tests/train/test_pretrain_selection.py's, through pipelines/nethack-ablation.py.)"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
GRAPH = ROOT.parent / "shared" / "data" / "touchdown"
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
for k in ("TOUCHDOWN_SEGMENTATION", "TOUCHDOWN_ROUTES", "TOUCHDOWN_GRAPH"):
    ENV.pop(k, None)
TINY = ["--batch-size", "2", "--seq-len", "2", "--eval-every", "2", "--checkpoint-every", "2"]
for kv in ("recurrent=false", "layers=1", "hidden=16", "channels=8", "emb=8", "text_emb=8", "text_hidden=8"):
    TINY += ["--model-args", kv]


def ablation(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "pipelines" / "ablation.py"), *map(str, args)],
                          capture_output=True, text=True, cwd=ROOT, env=ENV, timeout=600)


@pytest.fixture(scope="module")
def routes(tmp_path_factory):
    """train.json (3 routes) and dev.json (2) of linked panoramas, and a random map for each."""
    if not (GRAPH / "nodes.txt").exists():
        pytest.skip(f"the Touchdown graph is not at {GRAPH} (nodes.txt, links.txt)")
    from ldd_envs.touchdown import load_graph
    graph = load_graph(GRAPH)
    rng = np.random.default_rng(3)
    root = tmp_path_factory.mktemp("td")
    maps = {}
    for split, lengths in (("train", (6, 5, 5)), ("dev", (5, 4))):
        lines = []
        for i, n in enumerate(lengths):
            while True:  # a self-avoiding walk of n linked panoramas
                path = [graph.panoids[int(rng.integers(len(graph)))]]
                while len(path) < n and (nxt := [q for q in graph.neighbours(path[-1]) if q not in path]):
                    path.append(nxt[int(rng.integers(len(nxt)))])
                if len(path) == n:
                    break
            maps.update({p: rng.integers(0, 19, (47, 128)).astype(np.uint8) for p in path})
            lines.append(json.dumps({"route_id": f"{split}{i}", "navigation_text": "Walk to the corner.",
                                     "route_panoids": path, "start_heading": graph.heading(path[0], path[1]),
                                     "end_heading": 0.0, "main_pano": path[-1]}) + "\n")
        (root / f"{split}.json").write_text("".join(lines))
    np.savez_compressed(root / "maj_ds_a10.npz", **maps)
    return root


def test_touchdown_no_desc_against_full(routes, tmp_path):
    runs, ds = tmp_path / "runs", tmp_path / "td"
    args = ["--env", "touchdown", "--routes", routes, "--segmentation", routes / "maj_ds_a10.npz",
            "--graph", GRAPH, "--dataset", ds, "--runs", runs, "--seeds", "0", "--steps", "2", "--", *TINY]
    res = ablation(*args)
    assert res.returncode == 0, res.stdout + res.stderr
    lines = res.stdout.splitlines()
    assert lines[0].startswith("ingesting 2 route file(s)")
    assert "| model | seeds | cells | copy | changed cells | kept cells |" in lines
    rows = json.loads(lines[-1])["rows"]
    assert json.loads(lines[-1])["ablation"] == "touchdown-language" and list(rows) == ["full", "no-desc"]
    for name, row in rows.items():
        assert row["seeds"] == 1 and row["steps"] == 2 and row["held_out"] == {"split": "dev", "episodes": 2}
        for k in ("cell_acc", "copy_acc", "kept_acc"):
            assert 0 <= row[k]["mean"] <= 1 and row[k]["sd"] == 0
        assert any(ln.startswith(f"| {name} | 1 | {row['cell_acc']['mean']:.4f} ± 0.0000") for ln in lines)
    configs = {n: json.loads((runs / f"{n}-seed0" / "config.json").read_text())
               for n in ("full", "no-caption")}
    assert not configs["full"]["config"]["drop"] and configs["no-caption"]["config"]["drop"] == ["caption"]
    assert all(c["config"]["target"] == "segmentation" for c in configs.values())
    fields = {n: c["dataset"]["fields"] for n, c in configs.items()}
    assert "caption" in fields["full"] and "caption" not in fields["no-caption"]
    assert "segmentation" in fields["full"]
    again = ablation(*args)  # every stage done: only the table, the same
    assert again.returncode == 0, again.stderr
    assert again.stdout.splitlines() == [ln for ln in lines if ln.startswith("|")] + [lines[-1]]

def test_touchdown_without_maps_or_routes_says_what_is_missing(routes, tmp_path):
    res = ablation("--env", "touchdown", "--routes", routes, "--runs", tmp_path)
    assert res.returncode == 1 and res.stderr.strip().splitlines() == [
        "ablation.py --env touchdown: no segmentation maps: give --segmentation PATH (or set "
        "TOUCHDOWN_SEGMENTATION) to maj_ds_a10.npz, SILG's SymTouchdown maps, which the model predicts; they "
        "are handed out on request (docs/touchdown.md)"]
    res = ablation("--env", "touchdown", "--routes", routes, "--segmentation", tmp_path / "nope.npz")
    assert res.returncode == 1 and res.stderr.strip() == (
        f"ablation.py --env touchdown: --segmentation {tmp_path / 'nope.npz'}: no such file "
        "(the segmentation maps, maj_ds_a10.npz)")
    res = ablation("--env", "touchdown", "--segmentation", routes / "maj_ds_a10.npz")
    assert res.returncode == 1 and "no routes: give --routes DIR" in res.stderr
    assert not list(tmp_path.iterdir())  # nothing made
