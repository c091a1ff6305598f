"""The `ldd-data` commands: output, exit codes, error messages."""
import json
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner

import ldd_data
from ldd_data import Episode, TrajectoryWriter
from ldd_data.sources.nethack.screen import NETHACK_TTY_FIELDS
from ldd_data.sources.report import IngestReport
from ldd_envs.commands import main


@pytest.fixture
def screens(tmp_path):
    path = tmp_path / "screens"
    chars = np.full((3, 24, 80), ord(" "), np.uint8)
    chars[:, 0, :5] = np.frombuffer(b"Hello", np.uint8)
    chars[1, 10, 40] = ord("@")
    chars[:, 23, :7] = np.frombuffer(b"Dlvl:1 ", np.uint8)
    with TrajectoryWriter(path, fields=NETHACK_TTY_FIELDS) as w:
        w.add_episode(Episode(steps={"tty_chars": chars, "tty_colors": np.zeros((3, 24, 80), np.int8),
                                     "tty_cursor": np.array([[0, 5]] * 3, np.uint8),
                                     "message": ["Hello"] * 3, "status": ["\nDlvl:1"] * 3},
                              source="test", task="find the stairs"))
    return path


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_show_prints_the_screen_and_language(screens):
    r = run("show", screens, "--episode", 0, "--step", 1)
    assert r.exit_code == 0, r.output
    lines = r.output.splitlines()
    screen = [line for line in lines if line.startswith("|") and line.endswith("|")]
    assert len(screen) == 24 and all(len(row) == 82 for row in screen)
    assert screen[0].startswith("|Hello ") and screen[10][41] == "@"
    assert "message: 'Hello'" in r.output and "task: find the stairs" in r.output
    assert "action: None (source: none)" in r.output
    r = run("show", screens, "--episode", 0, "--step", 3)
    assert r.exit_code != 0 and "has 3 steps; no step 3" in r.output
    r = run("show", screens, "--episode", 7)
    assert r.exit_code != 0 and "no episode 7" in r.output


def test_info_validate_and_export(screens, tmp_path):
    r = run("info", screens)
    assert r.exit_code == 0 and "1 episodes, 3 steps" in r.output and "tty_chars" in r.output
    r = run("validate", screens)
    assert r.exit_code == 0 and "ok" in r.output
    r = run("export-hf", screens, tmp_path / "hf")
    assert r.exit_code == 0, r.output
    assert ldd_data.open(tmp_path / "hf").num_steps == 3


def test_validate_exits_nonzero_listing_every_problem(screens):
    m = json.loads((screens / "manifest.json").read_text())
    victims = [r for r in m["files"] if r.endswith(("steps.parquet", "stats.json"))]
    for rel in victims:
        (screens / rel).write_bytes(b"garbage")
    r = run("validate", screens)
    assert r.exit_code == 1
    for rel in victims:
        assert rel in r.output
    assert f"{len([x for x in r.output.splitlines() if x.startswith('problem:')])} problems" in r.output


def test_missing_dataset_is_a_clear_error(tmp_path):
    r = run("stats", tmp_path / "nothing-here")
    assert r.exit_code == 1 and "no such dataset directory" in r.output and "Traceback" not in r.output


def test_console_scripts_are_installed():
    for cmd in ("ldd-data", "ldd-train"):
        exe = __import__("pathlib").Path(sys.executable).with_name(cmd)
        r = subprocess.run([str(exe), "--version"], capture_output=True, text=True, check=False)
        assert r.returncode == 0 and "0.1.0" in r.stdout


@pytest.mark.parametrize("command", ["ttyrec", "rollouts", "alfworld", "touchdown"])
def test_ingest_commands_pass_the_codec(tmp_path, monkeypatch, command):
    """--codec blosc|zstd (default blosc) reaches the ingester; other values (lz4 too) are refused."""
    import importlib
    target = {"ttyrec": ("ldd_data.sources.nethack.recordings", "ingest_ttyrec"),
              "rollouts": ("ldd_envs.rollouts", "ingest_rollouts"),
              "alfworld": ("ldd_data.sources.alfworld", "ingest_alfworld"),
              "touchdown": ("ldd_data.sources.touchdown", "ingest_touchdown")}[command]
    seen = []

    def fake(*a, **kw):
        seen.append(kw["codec"])
        return IngestReport({"inputs": 0})
    monkeypatch.setattr(importlib.import_module(target[0]), target[1], fake)
    src = tmp_path / "src"
    src.mkdir()
    args = {"ttyrec": ["ingest", "ttyrec", src],
            "rollouts": ["ingest", "rollouts", "--env", "x", "--episodes", 1],
            "alfworld": ["ingest", "alfworld", src],
            "touchdown": ["ingest", "touchdown", src, "--graph", src]}[command]
    args = args + ["--out", tmp_path / "ds"]
    for extra, want in (([], "blosc"), (["--codec", "zstd"], "zstd")):
        r = run(*args, *extra)
        assert r.exit_code == 0, r.output
        assert seen[-1] == want
    for bad in ("snappy", "lz4"):  # lz4 (format 1.1's numcodecs.lz4) is read, never offered for writing
        r = run(*args, "--codec", bad)
        assert r.exit_code == 2 and bad in r.output


def test_ingest_ttyrec_threads_flag_reaches_the_ingester(tmp_path, monkeypatch):
    import ldd_data.sources.nethack.recordings as rec
    seen = []

    def fake(*a, **kw):
        seen.append(kw["threads"])
        return IngestReport({"games": 0}, "frames")
    monkeypatch.setattr(rec, "ingest_ttyrec", fake)
    src = tmp_path / "src"
    src.mkdir()
    for extra, want in (([], True), (["--no-threads"], False), (["--threads"], True)):
        r = run("ingest", "ttyrec", src, "--out", tmp_path / "ds", *extra)
        assert r.exit_code == 0, r.output
        assert seen[-1] is want


def test_frames_are_explained_beside_steps(tmp_path):
    """`record nethack` counts game steps, `ingest ttyrec` frames (terminal-output records): each line says
    which it counts, so 400 steps recorded and 512 frames ingested read as the same games."""
    line = IngestReport(found={"games": 1}, amount="frames",
                        sources=[{"source": "a", "status": "ok", "frames": 512}], seconds=1.0).headline("ds")
    assert "512 frames (terminal-output records; a game step may print several) in 1.0 s" in line
    line = IngestReport(found={"episodes": 1}, sources=[{"source": "a", "status": "ok", "steps": 9}])
    assert "9 steps in" in line.headline("d")
    r = run("record", "nethack", "--episodes", 1, "--max-steps", 5, "--out", tmp_path / "rec")
    assert r.exit_code == 0, r.output
    assert "5 steps (game actions; `ingest ttyrec` counts frames, the terminal-output records" in r.output
