"""Every input file is accounted for (issue 11, item 3): each file under the paths given that looks like
a recording is ingested, already in, failed or ignored with its reason; FIFOs never hang the search;
symlinks out of the tree are followed only when asked; an empty input is a warning and exit 1."""
import bz2
import json
import lzma
import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from ldd_data.cli import main
from ldd_data.sources.nethack.recordings import ingest_ttyrec

REPORT = "ingest-report.json"

NLE_TESTS = Path(__import__("nle").__file__).parent / "tests"
EIGHT = sorted(NLE_TESTS.glob("*.ttyrec*.bz2"))  # 6 public-server names, 2 NLE names
NLE_GAME = NLE_TESTS / "nle.2783801.0.ttyrec3.bz2"
needs_nle_files = pytest.mark.skipif(len(EIGHT) != 8, reason="nle's test recordings are not installed")


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def report(out):
    return json.loads((Path(out) / REPORT).read_text())


@needs_nle_files
def test_nle_and_public_server_names_side_by_side_all_ingest(tmp_path):
    d = tmp_path / "mixed"
    d.mkdir()
    for f in EIGHT:
        shutil.copy(f, d)
    shutil.copy(NLE_TESTS / "2009-02-05.10_33_51.frame.10.txt", d)  # no recording: not listed
    r = ingest_ttyrec([d], tmp_path / "ds", progress=False)
    s = r["summary"]
    assert (s["games"], s["ok"], s["failed"]) == (8, 8, 0) and s["ignored"] == 0
    assert sorted(e["source"] for e in r["sources"]) == sorted(f.name for f in EIGHT)
    assert {e["layout"] for e in r["sources"] if e["source"].startswith("nle.")} == {"nle"}
    assert all(e["frames"] > 0 for e in r["sources"])
    again = ingest_ttyrec([d], tmp_path / "ds", progress=False)["summary"]
    assert (again["ok"], again["skipped"]) == (0, 8)


def test_xz_recordings_in_a_directory_are_games(tmp_path):
    d = tmp_path / "xz"
    d.mkdir()
    (d / "g.ttyrec3.xz").write_bytes(lzma.compress(bz2.decompress(NLE_GAME.read_bytes())))
    r = ingest_ttyrec([d], tmp_path / "ds", progress=False)
    assert (r["summary"]["ok"], r["sources"][0]["source"]) == (1, "g.ttyrec3.xz")
    assert r["sources"][0]["frames"] > 50


def test_a_recording_named_otherwise_is_listed_with_the_reason(tmp_path):
    d = tmp_path / "in"
    d.mkdir()
    shutil.copy(NLE_GAME, d / "game.bin")
    (d / "notes.txt").write_text("not a recording\n")
    r = run("ingest", "ttyrec", d, "--out", tmp_path / "ds", "--allow-empty")
    assert r.exit_code == 0, r.output
    (entry,) = report(tmp_path / "ds")["sources"]
    assert entry["source"] == str(d / "game.bin") and entry["status"] == "ignored"
    assert "by its content" in entry["reason"] and "1 ignored" in r.output


def _cli_in_subprocess(*args, timeout=60):
    """The command in its own process, so that a regression that blocks on a FIFO fails, not hangs."""
    code = "import sys; from ldd_data.cli import main; sys.argv[0] = 'ldd-data'; main()"
    return subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, check=False)


def test_fifos_and_symlinks_to_them_are_ignored_not_waited_on(tmp_path):
    d = tmp_path / "nle_dir"
    d.mkdir()
    shutil.copy(NLE_GAME, d)
    os.mkfifo(d / "nle.1.0.ttyrec3.bz2")
    os.symlink(d / "nle.1.0.ttyrec3.bz2", d / "nle.2.0.ttyrec3.bz2")
    p = _cli_in_subprocess("ingest", "ttyrec", d, "--out", tmp_path / "ds")
    assert p.returncode == 0, p.stderr
    rep = report(tmp_path / "ds")
    ignored = {Path(e["source"]).name: e["reason"] for e in rep["sources"] if e["status"] == "ignored"}
    assert ignored == {"nle.1.0.ttyrec3.bz2": "a FIFO, not a regular file",
                       "nle.2.0.ttyrec3.bz2": "symlink to a FIFO, not a regular file"}
    assert (rep["summary"]["ok"], rep["summary"]["ignored"]) == (1, 2)
    assert "2 ignored" in p.stdout and "ignored: " in p.stderr


def test_a_fifo_named_as_an_alfworld_trace_is_ignored(tmp_path):
    d = tmp_path / "traces"
    d.mkdir()
    os.mkfifo(d / "t.jsonl")
    p = _cli_in_subprocess("ingest", "alfworld", d, "--out", tmp_path / "ds", "--allow-empty")
    assert p.returncode == 0, p.stderr
    (entry,) = report(tmp_path / "ds")["sources"]
    assert (entry["status"], entry["reason"]) == ("ignored", "not a regular file")


def test_symlinks_out_of_the_tree_are_followed_only_when_asked(tmp_path):
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    shutil.copy(NLE_GAME, outside / "nle.9.0.ttyrec3.bz2")
    d = tmp_path / "in"
    d.mkdir()
    shutil.copy(NLE_GAME, d / "nle.8.0.ttyrec3.bz2")
    (d / "sub").mkdir()
    os.symlink(outside / "nle.9.0.ttyrec3.bz2", d / "sub" / "linked.ttyrec3.bz2")
    os.symlink(d / "nle.8.0.ttyrec3.bz2", d / "sub" / "inside.ttyrec3.bz2")  # inside the tree: followed
    r = run("ingest", "ttyrec", d, "--out", tmp_path / "ds")
    assert r.exit_code == 0, r.output
    rep = report(tmp_path / "ds")
    by_name = {Path(e["source"]).name: e for e in rep["sources"]}
    assert by_name["linked.ttyrec3.bz2"]["status"] == "ignored"
    assert "outside" in by_name["linked.ttyrec3.bz2"]["reason"]
    assert "--follow-symlinks" in by_name["linked.ttyrec3.bz2"]["reason"]
    assert by_name["nle.8.0.ttyrec3.bz2"]["status"] == "ok"
    assert by_name["inside.ttyrec3.bz2"]["status"] == "skipped"  # the same bytes: already in
    assert rep["summary"]["follow_symlinks"] is False and rep["summary"]["followed_symlinks"] == []

    r = run("ingest", "ttyrec", d, "--out", tmp_path / "ds2", "--follow-symlinks")
    assert r.exit_code == 0, r.output
    rep = report(tmp_path / "ds2")
    assert {e["status"] for e in rep["sources"]} == {"ok", "skipped"} and rep["summary"]["ok"] == 1
    # the outside file has the same bytes as the inside one: it is found, and is already in
    link = f"{d / 'sub' / 'linked.ttyrec3.bz2'} -> {outside / 'nle.9.0.ttyrec3.bz2'}"
    assert rep["summary"]["followed_symlinks"] == [link]
    assert rep["summary"]["follow_symlinks"] is True


@pytest.mark.parametrize("command", ["ttyrec", "alfworld"])
def test_an_empty_input_directory_is_a_warning_and_exit_1_unless_allowed(tmp_path, command):
    (tmp_path / "empty").mkdir()
    r = run("ingest", command, tmp_path / "empty", "--out", tmp_path / "ds")
    assert r.exit_code == 1, r.output
    assert f"warning: {tmp_path / 'empty'}: nothing to ingest" in r.output
    assert report(tmp_path / "ds")["warnings"] and report(tmp_path / "ds")["summary"]["warnings"] == 1
    r = run("ingest", command, tmp_path / "empty", "--out", tmp_path / "ds", "--allow-empty")
    assert r.exit_code == 0, r.output
    assert "warning:" in r.output


def test_an_empty_touchdown_routes_file_gets_an_entry(tmp_path):
    g = tmp_path / "graph"
    g.mkdir()
    (g / "nodes.txt").write_text("a,0,40.0,-73.0\nb,90,40.0001,-73.0\n")
    (g / "links.txt").write_text("a,0,b\nb,180,a\n")
    (tmp_path / "train.json").write_text("\n")
    r = run("ingest", "touchdown", tmp_path / "train.json", "--graph", g, "--out", tmp_path / "ds")
    assert r.exit_code == 1, r.output
    (entry,) = report(tmp_path / "ds")["sources"]
    assert (entry["source"], entry["status"], entry["reason"]) == (str(tmp_path / "train.json"), "ignored",
                                                                   "no routes in the file")
    r = run("ingest", "touchdown", tmp_path / "train.json", "--graph", g, "--out", tmp_path / "ds",
            "--allow-empty")
    assert r.exit_code == 0, r.output


def _v1(sec, usec, data):
    return struct.pack("<iii", sec, usec, len(data)) + data


def test_negative_and_backwards_timestamps_are_warned_and_counted(tmp_path, caplog):
    d = tmp_path / "in"
    d.mkdir()
    (d / "g.ttyrec").write_bytes(_v1(100, 0, b"\x1b[2Jhello") + _v1(50, 0, b"a") + _v1(-7, 0, b"b")
                                 + _v1(60, 0, b"c"))
    with caplog.at_level("WARNING"):
        r = ingest_ttyrec([d], tmp_path / "ds", progress=False)
    (e,) = r["sources"]
    assert e["status"] == "ok" and e["timestamps"] == {"negative": 1, "backwards": 2}
    assert r["summary"]["bad_timestamps"] == 1 and r["summary"]["warnings"] == 1
    assert "1 negative and 2 backwards" in r["warnings"][0] and "backwards" in caplog.text


def test_directory_symlinks_never_loop_and_are_listed(tmp_path):
    from ldd_data.sources.nethack.layout import find_inputs
    d, out = tmp_path / "in", tmp_path / "out"
    (d / "b").mkdir(parents=True)
    out.mkdir()
    shutil.copy(NLE_GAME, d / "b" / "x.ttyrec3.bz2")
    shutil.copy(NLE_GAME, out / "y.ttyrec3.bz2")
    os.symlink(d / "b", d / "a_link")   # inside: scanned as itself
    os.symlink(d, d / "b" / "up")        # a loop
    os.symlink(out, d / "c_out")         # out of the tree
    os.symlink(d, out / "back")          # and back in
    plain = find_inputs([d])
    assert [g.rel for g in plain.games] == [["b/x.ttyrec3.bz2"]]
    assert sorted(Path(e["source"]).name for e in plain.ignored) == ["a_link", "c_out", "up"]
    followed = find_inputs([d], follow_symlinks=True)
    assert [g.rel for g in followed.games] == [["b/x.ttyrec3.bz2"], ["c_out/y.ttyrec3.bz2"]]
    assert followed.followed == [f"{d / 'c_out'} -> {out}"]
    assert sorted(Path(e["source"]).name for e in followed.ignored) == ["a_link", "back", "up"]
