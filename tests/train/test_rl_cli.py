"""`ldd-train rl` and `ldd-train evaluate-policy` from the command line: the one-line errors a user
meets (a method that needs a teacher, an unknown environment, a teacher for another game, a resumed
run with other settings) and a short run whose policy.pt2 the evaluation scores."""
from __future__ import annotations

import json

from click.testing import CliRunner

from ldd_train.cli import main
from ldd_train.models import DynamicsModel, save_teacher
from ldd_train.rl import observations
from ldd_train.rl.envs import make_env

SMALL = ["--model-args", "recurrent=false", "--model-args", "layers=1", "--model-args", "hidden=32",
         "--model-args", "channels=16"]
QUICK = ["--actors", "0", "--envs-per-actor", "4", "--unroll", "4", "--frames", "32", "--eval-episodes", "10",
         "--eval-envs", "5", "--no-progress", *SMALL]


def run(*args):
    return CliRunner().invoke(main, list(args))


def one_line_error(res, code: int = 2) -> str:
    """The one ``Error:`` line (a bad setting: a usage error, exit 2; a file that cannot be used: exit 1),
    never a traceback."""
    assert res.exit_code == code, res.output
    assert "Traceback" not in res.output, res.output
    lines = [ln for ln in res.output.strip().splitlines() if ln.startswith("Error:")]
    assert len(lines) == 1, res.output
    return lines[0]


def test_ldd_without_teacher(tmp_path):
    msg = one_line_error(run("rl", "--env", "two-exits-v0", "--method", "ldd", "--out", str(tmp_path / "r"),
                             *QUICK))
    assert "--method ldd (LDD) needs --teacher" in msg


def test_unknown_env_lists_the_known(tmp_path):
    msg = one_line_error(run("rl", "--env", "no-such-env", "--out", str(tmp_path / "r"), *QUICK))
    assert "unknown environment 'no-such-env'" in msg and "two-exits-v0" in msg and "messenger-stage1" in msg


def test_unknown_method_names_the_paper_names(tmp_path):
    msg = one_line_error(run("rl", "--env", "two-exits-v0", "--method", "ldd-init", "--out",
                             str(tmp_path / "r"),
                             *QUICK))
    assert "unknown --method 'ldd-init'" in msg and "ldd-no-init (LDD-init (no initialisation))" in msg


def untrained_teacher(env_id: str, path):
    """A teacher file with the fields and vocabularies of ``env_id`` (untrained: its shape is what counts)."""
    conv = observations.for_agent(make_env(env_id, "train"), vocab_episodes=5)
    save_teacher(DynamicsModel("grid_text", conv.fields, "symbols", {"layers": 1, "hidden": 32}), path,
                 extra={"vocabs": {n: v.to_json() for n, v in conv.vocabs.items()}})
    return path


def test_teacher_of_another_game_names_the_fields(tmp_path):
    path = untrained_teacher("messenger-stage1", tmp_path / "messenger-teacher.pt")
    msg = one_line_error(run("rl", "--env", "two-exits-v0", "--method", "ldd", "--teacher", str(path),
                             "--out", str(tmp_path / "r"), *QUICK), code=1)
    assert "teacher does not match environment two-exits-v0" in msg and "manual" in msg and "symbols" in msg


def test_missing_teacher_file(tmp_path):
    msg = one_line_error(run("rl", "--env", "two-exits-v0", "--method", "ldd", "--teacher",
                             str(tmp_path / "nope"),
                             "--out", str(tmp_path / "r"), *QUICK), code=1)
    assert "no teacher file there" in msg


def test_run_resume_refusal_and_evaluate_policy(tmp_path):
    out = tmp_path / "r"
    res = run("rl", "--env", "two-exits-v0", "--out", str(out), *QUICK)
    assert res.exit_code == 0, res.output
    result = json.loads(res.output.strip().splitlines()[-1])
    assert result["frames"] == 32 and (out / "policy.pt2").is_file() and (out / "policy.pt2.json").is_file()
    cfg = json.loads((out / "config.json").read_text())
    # resolved from the preset and the environment's defaults
    assert cfg["config"]["init"] == "none" and cfg["config"]["alpha_d"] == 0.0 and cfg["teacher"] is None
    again = one_line_error(run("rl", "--env", "two-exits-v0", "--out", str(out), *QUICK))
    assert "already holds a run" in again
    clash = one_line_error(run("rl", "--resume", "--out", str(out), "--unroll", "8", "--no-progress"))
    assert "these settings differ from the saved run" in clash and "unroll (saved 4, now 8)" in clash
    res = run("evaluate-policy", "--policy", str(out / "policy.pt2"), "--env", "two-exits-v0", "--episodes",
              "10",
              "--envs", "5")
    assert res.exit_code == 0, res.output
    scored = json.loads(res.output.strip().splitlines()[-1])
    assert scored["greedy"]["episodes"] == scored["sampled"]["episodes"] == 10
    g = scored["greedy"]
    assert 0 <= g["win_low"] <= g["win_rate"] <= g["win_high"] <= 1
    bad = one_line_error(run("evaluate-policy", "--policy", str(out / "config.json"), "--env",
                             "two-exits-v0"), code=1)
    assert "config.json" in bad
    unknown = one_line_error(run("evaluate-policy", "--policy", str(out / "policy.pt2"), "--env",
                                 "no-such-env"))
    assert "unknown environment 'no-such-env'" in unknown and "two-exits-v0" in unknown


def test_model_option_without_and_with_a_teacher(tmp_path):
    """--model picks the registry encoder of an agent trained from scratch; with a teacher the agent has
    the teacher's encoder, and another --model is refused in one line."""
    out = tmp_path / "text"
    res = run("rl", "--env", "two-exits-v0", "--model", "grid_text", "--model-size", "paper",
              "--out", str(out), *QUICK)
    assert res.exit_code == 0, res.output
    agent = json.loads((out / "config.json").read_text())["agent"]
    assert agent["encoder"] == "grid_text" and agent["settings"]["size"] == "paper"
    path = untrained_teacher("two-exits-v0", tmp_path / "teacher.pt")
    msg = one_line_error(run("rl", "--env", "two-exits-v0", "--method", "ldd", "--teacher", str(path),
                             "--model", "emma", "--out", str(tmp_path / "r"), *QUICK))
    assert "--model emma: the agent takes the encoder of its teacher" in msg and "grid_text" in msg


def test_evaluate_policy_plays_the_scripted_expert():
    """A policy that reads the game's state (the expert) is handed the game it plays: it wins them all."""
    res = run("evaluate-policy", "--policy", "expert", "--env", "two-exits-v0", "--episodes", "20",
              "--envs", "4")
    assert res.exit_code == 0, res.output
    scored = json.loads(res.output.strip().splitlines()[-1])
    assert scored["greedy"]["win_rate"] == scored["sampled"]["win_rate"] == 1.0
