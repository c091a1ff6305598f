"""The ldd-data commands end every expected failure as one ``Error:`` line naming the path and the problem
(exit 1; 2 for usage), never a traceback, and refuse nonsense options naming them (issue 11, item 5)."""
import errno
import json
import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

NLE_GAME = Path(__import__("nle").__file__).parent / "tests" / "nle.2783801.0.ttyrec3.bz2"
TRACE = {"format": "ldd-alfworld-trace", "version": 1,
         "scene": "You are in a room. Your task is to: put a mug on the desk.", "admissible": ["look"],
         "steps": [{"command": "go to desk 1", "feedback": "You arrive at desk 1.", "admissible": ["look"]}]}


def run(*args):
    from ldd_envs.commands import main  # the ldd-data console script: ldd_data's commands and rollouts
    return CliRunner().invoke(main, [str(a) for a in args])


def one_error(r, code=1, *needles):
    """Exit ``code``, no traceback, exactly one ``Error:`` line, containing every needle."""
    assert r.exit_code == code, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    lines = r.output.replace("\r", "\n").splitlines()  # a progress bar may precede the error
    errors = [line for line in lines if line.startswith("Error:")]
    assert len(errors) == 1 and "Traceback" not in r.output, r.output
    for n in needles:
        assert n in errors[0], errors[0]
    return errors[0]


@pytest.fixture
def trace(tmp_path):
    f = tmp_path / "traces.jsonl"
    f.write_text(json.dumps(TRACE) + "\n")
    return f


@pytest.fixture
def dataset(tmp_path, trace):
    assert run("ingest", "alfworld", trace, "--out", tmp_path / "ds").exit_code == 0
    return tmp_path / "ds"


def test_out_is_a_file_or_under_one_or_read_only(tmp_path, trace, monkeypatch):
    f = tmp_path / "afile"
    f.write_text("x")
    one_error(run("ingest", "alfworld", trace, "--out", f), 2, "--out", "is a file")
    one_error(run("ingest", "ttyrec", NLE_GAME, "--out", f / "ds"), 1, f"{f / 'ds'}", "not a directory")
    one_error(run("export-hf", f, f / "hf"), 1, str(f))

    def read_only(path, *a, **k):
        raise OSError(errno.EROFS, "Read-only file system", str(path))
    monkeypatch.setattr(Path, "mkdir", read_only)
    one_error(run("ingest", "alfworld", trace, "--out", tmp_path / "new"), 1, str(tmp_path / "new"),
              "read-only file system")


def test_a_held_writer_lock_is_one_line(tmp_path, trace, dataset):
    from ldd_data.format.writer import TrajectoryWriter
    with TrajectoryWriter(dataset):
        for cmd in (["ingest", "alfworld", trace, "--out", dataset],
                    ["ingest", "ttyrec", NLE_GAME, "--out", dataset]):
            one_error(run(*cmd), 1, ".writer.lock", "being written")


def test_disk_full_stops_the_run_cleans_staging_and_writes_the_report(tmp_path, trace, monkeypatch):
    real = pq.write_table

    def full(table, where, *a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")  # as a real write reports it: no path
    monkeypatch.setattr(pq, "write_table", full)
    for out, cmd in ((tmp_path / "ds", ["ingest", "alfworld", trace]),
                     (tmp_path / "nh", ["ingest", "ttyrec", NLE_GAME])):
        cmd += ["--out", out]
        one_error(run(*cmd), 1, "no space left on device", str(out))
        staged = out / "_staging"
        assert not staged.exists() or not any(staged.iterdir())
        rep = json.loads((out / "ingest-report.json").read_text())
        assert any("no space left" in p.lower() and "run again" in p for p in rep["problems"]), rep
    games = tmp_path / "games"  # and in forked workers (they inherit the patch)
    games.mkdir()
    for n in range(3):
        shutil.copy(NLE_GAME, games / f"nle.{n}.0.ttyrec3.bz2")
    (games / "nle.1.0.ttyrec3.bz2").write_bytes(NLE_GAME.read_bytes()[:-1] + b"\0")  # other bytes: new games
    (games / "nle.2.0.ttyrec3.bz2").write_bytes(NLE_GAME.read_bytes()[:-2] + b"\0\0")
    one_error(run("ingest", "ttyrec", games, "--out", tmp_path / "par", "--workers", 2), 1,
              "No space left on device")
    rep = json.loads((tmp_path / "par" / "ingest-report.json").read_text())
    assert any("No space left on device" in p for p in rep["problems"]), rep
    monkeypatch.setattr(pq, "write_table", real)
    r = run("ingest", "alfworld", trace, "--out", tmp_path / "ds")  # the disk has room again: the run goes on
    assert r.exit_code == 0 and "1 ingested" in r.output, r.output


def test_show_on_a_damaged_shard(dataset):
    for f in (dataset / "shards").rglob("*.parquet"):
        f.write_bytes(b"PAR1 not really")
    one_error(run("show", dataset, "--episode", 0), 1, str(dataset / "shards"))


def test_touchdown_graph_and_segmentation_problems(tmp_path):
    routes = tmp_path / "train.json"
    routes.write_text(json.dumps({"route_id": 1, "navigation_text": "go", "route_panoids": ["a", "b"]})
                      + "\n")
    empty = tmp_path / "empty"
    empty.mkdir()
    one_error(run("ingest", "touchdown", routes, "--graph", empty, "--out", tmp_path / "d1"), 1,
              str(empty / "nodes.txt"), "cannot read")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "nodes.txt").write_text("a,0,40.0\n")
    (bad / "links.txt").write_text("a,0,b\n")
    one_error(run("ingest", "touchdown", routes, "--graph", bad, "--out", tmp_path / "d2"), 1,
              f"{bad / 'nodes.txt'}:1", "expected 4")
    good = tmp_path / "good"
    good.mkdir()
    (good / "nodes.txt").write_text("a,0,40.0,-73.0\nb,90,40.0001,-73.0\n")
    (good / "links.txt").write_text("a,0,b\nb,180,a\n")
    seg = tmp_path / "seg.npz"
    seg.write_bytes(b"\x93NUMPY garbage, not a zip of maps" * 20)
    one_error(run("ingest", "touchdown", routes, "--graph", good, "--segmentation", seg,
                  "--out", tmp_path / "d3"),
              1, str(seg), "not a .npz")


@pytest.mark.parametrize("option,value", [("--episodes", -1), ("--workers", 0), ("--workers", -2),
                                          ("--max-steps", -1), ("--seed", -5)])
def test_rollouts_ranges_are_refused_naming_the_option(tmp_path, option, value):
    args = {"--episodes": 1, "--workers": 1, "--max-steps": 3, "--seed": 0, option: value}
    r = run("ingest", "rollouts", "--env", "rtfm-s1-v0", *[x for kv in args.items() for x in kv],
            "--out", tmp_path / "ds")
    one_error(r, 2, option)
    assert not (tmp_path / "ds").exists()


@pytest.mark.parametrize("cmd", [["ingest", "ttyrec", NLE_GAME, "--workers", 0],
                                 ["record", "nethack", "--episodes", -1],
                                 ["record", "nethack", "--episodes", 1, "--max-steps", 0]])
def test_other_ranges_are_refused_naming_the_option(tmp_path, cmd):
    one_error(run(*cmd, "--out", tmp_path / "x"), 2,
              next(str(a) for a in cmd[::-1] if str(a).startswith("--")))


def test_export_never_writes_outside_out_for_a_crafted_split(tmp_path, dataset):
    m = json.loads((dataset / "manifest.json").read_text())
    for f in (dataset / "shards").rglob("episodes.parquet"):
        t = pq.read_table(f)
        i = t.schema.get_field_index("split")
        pq.write_table(t.set_column(i, "split", pa.array(["../../evil"] * t.num_rows)), f)
    m["splits"] = ["../../evil"]
    m["counts"]["splits"] = {"../../evil": m["counts"]["splits"]["train"]}
    (dataset / "manifest.json").write_text(json.dumps(m))
    (tmp_path / "x").mkdir()
    one_error(run("export-hf", dataset, tmp_path / "x" / "hf"), 1, "'../../evil'", "not a valid split name")
    assert not (tmp_path / "evil").exists() and not (tmp_path / "x" / "evil").exists()
    assert sorted(p.name for p in (tmp_path / "x").iterdir()) == []
    r = run("validate", dataset)
    assert r.exit_code == 1 and "not a valid split name" in r.output
    # the manifest honest, only the episodes table crafted: the reader opens it, the exporter refuses
    m["splits"], m["counts"]["splits"] = ["train"], {"train": m["counts"]["splits"]["../../evil"]}
    (dataset / "manifest.json").write_text(json.dumps(m))
    one_error(run("export-hf", dataset, tmp_path / "x" / "hf"), 1, "'../../evil'", "not a valid split name")
    assert not (tmp_path / "evil").exists() and sorted((tmp_path / "x").iterdir()) == []


def test_the_hub_reader_applies_the_same_split_rule(tmp_path, dataset):
    from ldd_data.format.files import DatasetError
    from ldd_data.hub import HubDataset
    assert run("export-hf", dataset, tmp_path / "hf").exit_code == 0
    m = json.loads((tmp_path / "hf" / "ldd_manifest.json").read_text())
    m["export"]["splits"] = {"../../../etc": 1}
    (tmp_path / "hf" / "ldd_manifest.json").write_text(json.dumps(m))
    with pytest.raises(DatasetError, match="not a valid split name"):
        _ = HubDataset(tmp_path / "hf").episodes
    shutil.rmtree(tmp_path / "hf")
