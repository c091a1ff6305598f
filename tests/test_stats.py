"""Statistics on a fixture whose answers are worked out by hand."""
import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

import ldd_data
from ldd_data import Episode, FieldSpec, TrajectoryWriter
from ldd_data.cli import main
from ldd_data.stats import dataset_stats

FIELDS = [FieldSpec("g", "uint8", (2, 2), "grid"), FieldSpec("msg", "string", (), "text"),
          FieldSpec("x", "float32", (), "scalar")]


@pytest.fixture
def known(tmp_path):
    path = tmp_path / "known"
    a = Episode(steps={"g": np.array([[[0, 1], [1, 1]], [[2, 2], [2, 2]]], np.uint8),
                       "msg": ["Hello world", ""], "x": [1.0, 3.0]},
                source="s1", split="train", task="Go north")
    b = Episode(steps={"g": np.zeros((3, 2, 2), np.uint8), "msg": [None, "hello HELLO there", "world"],
                       "x": [None, 2.0, 6.0], "action": [4, 5, 6], "action_source": "logged"},
                source="s2", split="test")
    with TrajectoryWriter(path, fields=FIELDS) as w:
        w.add_episode(a)
    with TrajectoryWriter(path) as w:  # statistics carry across sessions and shards
        w.add_episode(b)
    return path


def test_stats_numbers(known):
    s = dataset_stats(ldd_data.open(known))
    assert (s["episodes"], s["steps"]) == (2, 5)
    assert s["splits"] == {"train": {"episodes": 1, "steps": 2}, "test": {"episodes": 1, "steps": 3}}
    assert s["sources"] == {"s1": {"episodes": 1, "steps": 2}, "s2": {"episodes": 1, "steps": 3}}
    length = s["episode_length"]
    assert length["min"] == 2 and length["max"] == 3 and length["mean"] == 2.5
    g = s["fields"]["g"]
    assert g["histogram"] == {"0": 13, "1": 3, "2": 4} and g["count"] == 20
    m = s["fields"]["msg"]
    assert (m["count"], m["nulls"], m["nonempty"], m["tokens"], m["vocab_size"]) == (5, 1, 3, 6, 3)
    assert m["nonempty_fraction"] == pytest.approx(0.6)
    assert m["top_tokens"] == [["hello", 3], ["world", 2], ["there", 1]]
    x = s["fields"]["x"]
    assert (x["count"], x["nulls"], x["min"], x["max"], x["mean"]) == (4, 1, 1.0, 6.0, 3.0)
    assert x["std"] == pytest.approx(math.sqrt(14 / 4))
    act = s["fields"]["action"]
    assert (act["count"], act["nulls"], act["histogram"]) == (3, 2, {"4": 1, "5": 1, "6": 1})
    assert s["episode_fields"]["task"]["top_tokens"] == [["go", 1], ["north", 1]]
    assert s["episode_fields"]["task"]["nonempty"] == 1
    assert s["bytes_on_disk"]["total"] > 0 and s["bytes_on_disk"]["zarr"] > 0
    assert s["bytes_on_disk"]["parquet"] > 0
    assert s["source_files"] == 0


def test_stats_cli_json_and_text(known):
    r = CliRunner().invoke(main, ["stats", str(known), "--json"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.output)
    assert s["episodes"] == 2 and s["steps"] == 5
    r = CliRunner().invoke(main, ["stats", str(known)])
    assert r.exit_code == 0
    assert "2 episodes, 5 steps" in r.output
    assert ("msg              text  non-empty 60.0% of 5  tokens 6  vocab 3  "
            "top: hello:3, world:2, there:1") in r.output


def test_histogram_starts_at_the_shortest_episode_and_counts_read_right(known, tmp_path):
    s = dataset_stats(ldd_data.open(known))
    hist = s["episode_length"]["histogram"]
    assert hist[0]["from"] == 2 and hist[-1]["to"] == 4  # lengths 2 and 3: no bin below the minimum
    assert sum(h["episodes"] for h in hist) == 2
    r = CliRunner().invoke(main, ["stats", str(known)])
    assert "train" in r.output and "1 episode " in r.output and "1 episodes" not in r.output
    assert "0 source files" in r.output


def test_stats_plot(known, tmp_path):
    from PIL import Image
    out = tmp_path / "stats.png"
    r = CliRunner().invoke(main, ["stats", str(known), "--plot", str(out)])
    assert r.exit_code == 0, r.output
    assert r.output.strip().endswith(f"wrote {out}")
    with Image.open(out) as im:
        assert im.format == "PNG" and im.size[0] == 1100  # 11 inches at 100 dpi
    r = CliRunner().invoke(main, ["stats", str(known), "--plot", str(tmp_path / "stats.bmp")])
    assert r.exit_code == 2 and "stats.bmp: a .png or .svg file" in r.output
