"""The ingest/record commands of the Touchdown and ALFWorld sources: wiring, output, exit codes."""
import json
from pathlib import Path

import pytest
from click.testing import CliRunner

import ldd_data
from ldd_data.cli import main

GRAPH = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "touchdown"


def run(*args, env=None):
    return CliRunner().invoke(main, [str(a) for a in args], env=env)


@pytest.mark.skipif(not (GRAPH / "links.txt").is_file(), reason=f"the Touchdown graph is not at {GRAPH}")
def test_ingest_touchdown_command(tmp_path):
    from ldd_data.sources.touchdown import TouchdownGraph
    g = TouchdownGraph.load(GRAPH)
    start = next(iter(x.split(",")[0] for x in (GRAPH / "links.txt").read_text().splitlines()[1:3]))
    route, cur = [start], start
    for _ in range(5):
        nxt = min(g.neighbours(cur))
        route.append(nxt)
        cur = nxt
    good = {"route_id": 1, "navigation_text": "Go ahead past the café.", "route_panoids": route,
            "start_heading": 0.0, "end_heading": 90.0, "main_pano": route[-1],
            "td_location_text": "under the sign"}
    bad = dict(good, route_id=2, route_panoids=[start, "no-such-pano"])
    f = tmp_path / "train.json"
    f.write_text(json.dumps(good, ensure_ascii=False) + "\n" + json.dumps(bad) + "\n", encoding="utf-8")
    r = run("ingest", "touchdown", f, "--graph", GRAPH, "--out", tmp_path / "ds")
    assert r.exit_code == 1, r.output  # one route failed
    assert "1 ingested" in r.output and "1 failed" in r.output and "no-such-pano" in r.output
    ds = ldd_data.open(tmp_path / "ds")
    assert ds.num_episodes == 1 and ds.episode(0)["panoid"] == route
    assert ds.episode_info(0)["instruction"] == "Go ahead past the café."


def test_ingest_alfworld_command_and_record_without_data(tmp_path, monkeypatch):
    line = {"format": "ldd-alfworld-trace", "version": 1,
            "scene": "You are in a room. Your task is to: put a mug on the desk.",
            "admissible": ["look", "go to desk 1"],
            "steps": [{"command": "go to desk 1", "feedback": "You arrive at desk 1.",
                       "admissible": ["look"]}]}
    f = tmp_path / "traces.jsonl"
    f.write_text(json.dumps(line) + "\n")
    r = run("ingest", "alfworld", f, "--out", tmp_path / "ds")
    assert r.exit_code == 0, r.output
    assert "1 ingested" in r.output and "2 steps" in r.output
    # action-free by default, as every ingest command; --with-actions keeps the expert's commands
    ep = ldd_data.open(tmp_path / "ds").episode(0)
    assert ep["action_source"] == ["none", "none"] and ep["action"] == [None, None]
    r = run("ingest", "alfworld", f, "--with-actions", "--out", tmp_path / "ds-actions")
    assert r.exit_code == 0, r.output
    ep = ldd_data.open(tmp_path / "ds-actions").episode(0)
    assert ep["action_source"] == ["logged", "none"]
    monkeypatch.delenv("ALFWORLD_DATA", raising=False)
    r = run("record", "alfworld", "--episodes", 1, "--out", tmp_path / "t.jsonl")
    assert r.exit_code == 1 and "ALFWORLD_DATA is not set" in r.output and not (tmp_path / "t.jsonl").exists()


def test_a_rerun_keeps_the_first_runs_report(tmp_path):
    """ingest-report.json: a rerun that skips everything keeps what the first run did under `history`."""
    line = {"format": "ldd-alfworld-trace", "version": 1, "scene": "You are in a room.",
            "admissible": ["look"],
            "steps": [{"command": "look", "feedback": "Nothing.", "admissible": ["look"]}]}
    f = tmp_path / "traces.jsonl"
    f.write_text(json.dumps(line) + "\n")
    for _ in range(3):
        assert run("ingest", "alfworld", f, "--out", tmp_path / "ds").exit_code == 0
    report = json.loads((tmp_path / "ds" / "ingest-report.json").read_text())
    assert [e["status"] for e in report["sources"]] == ["skipped"] and report["summary"]["ok"] == 0
    first, second = report["history"]
    assert first["summary"]["ok"] == 1 and [e["status"] for e in first["sources"]] == ["ok"]
    assert first["sources"][0]["steps"] == 2
    assert second["summary"]["skipped"] == 1 and second["sources"] == []  # skips are not repeated
    assert not (tmp_path / "ds" / "_staging").exists()


def test_one_nethack_length_and_one_action_free_convention(monkeypatch):
    """`record nethack` and `ingest rollouts --env nethack` stop a game at the same default length; every
    ingest command that can store actions is action-free unless told --with-actions."""
    from ldd_data import cli as data_cli
    from ldd_envs import commands, rollouts
    record = data_cli.record.commands["nethack"]
    assert next(p.default for p in record.params if p.name == "max_steps") == data_cli.NETHACK_MAX_STEPS
    seen = {}

    def fake(env_id, out, episodes, **kw):
        seen[env_id] = kw
        raise ValueError("stop here")

    monkeypatch.setattr(rollouts, "ingest_rollouts", fake)
    for env in ("nethack", "rtfm-s1-v0"):
        r = CliRunner().invoke(commands.main, ["ingest", "rollouts", "--env", env, "--episodes", "1",
                                               "--out", "x"])
        assert r.exit_code == 1 and "stop here" in r.output
    assert seen["nethack"]["max_steps"] == data_cli.NETHACK_MAX_STEPS
    assert seen["rtfm-s1-v0"]["max_steps"] is None
    assert seen["nethack"]["action_free"] is True
    for name in ("rollouts", "alfworld"):
        params = commands.main.commands["ingest"].commands[name].params
        opt = next(p for p in params if p.name == "action_free")
        assert opt.default is True and opt.secondary_opts == ["--with-actions"], name
