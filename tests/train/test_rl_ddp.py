"""`ldd-train rl` under torchrun with two gloo processes on the CPU: the ranks end with the
same weights (each prints its weights' digest; rank 0's checkpoint has it too), frames count every
rank's environments, rank 0 alone writes the run, a resume with another world size is refused; and
IMPALA the same way, with in-turn acting and with actor processes."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ldd_train.rl.config import RLConfig
from ldd_train.rl.experiment import weights_sha256
from ldd_train.rl.learners import train
from ldd_train.runs import RunDir, read_metrics

ROOT = Path(__file__).resolve().parents[2]
T, E, WORLD, UPDATES = 4, 4, 2, 8
ARGS = ["--env", "two-exits-v0", "--envs-per-actor", str(E), "--unroll", str(T), "--frames",
        str(T * E * WORLD * UPDATES), "--lr", "0.003", "--ppo-epochs", "2", "--ppo-minibatches", "2",
        "--eval-episodes", "10", "--eval-envs", "10", "--log-every", "2", "--checkpoint-every", "4",
        "--threads", "1", "--no-progress", "--model-args", "recurrent=true", "--model-args", "layers=1",
        "--model-args", "hidden=32", "--model-args", "channels=16"]


def torchrun(port: int, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", str(WORLD),
                           "--master_port", str(port + os.getpid() % 90), "-m", "ldd_train.cli", "rl", *args],
                          env=env, cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_ppo_on_two_gloo_processes(tmp_path):
    out = tmp_path / "ddp"
    done = torchrun(29900, *ARGS, "--algo", "ppo", "--out", str(out))
    assert done.returncode == 0, done.stderr[-3000:]
    results = sorted((json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")),
                     key=lambda r: r["rank"])
    assert [r["rank"] for r in results] == [0, 1] and {r["world_size"] for r in results} == {WORLD}
    # identical weights on both ranks, and they are the ones rank 0 saved
    assert results[0]["weights_sha256"] == results[1]["weights_sha256"]
    run = RunDir(out)
    ck = run.load()
    assert ck["world_size"] == WORLD and len(ck["ranks"]) == WORLD
    assert ck["ranks"][0]["generator"].tolist() != ck["ranks"][1]["generator"].tolist()  # own sampling
    assert weights_sha256(ck["model"]) == results[0]["weights_sha256"]
    # frames over both ranks: every update counts T x E steps of each of the two processes
    rows = read_metrics(out / "metrics.csv")
    assert [int(r["frames"]) for r in rows] == [2 * u * T * E * WORLD for u in range(1, UPDATES // 2 + 1)]
    assert [int(r["updates"]) for r in rows] == [2, 4, 6, 8]
    assert ck["frames"] == T * E * WORLD * UPDATES and ck["updates"] == UPDATES
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["world_size"] == WORLD
    assert (out / "policy.pt2").exists() and json.loads((out / "result.json").read_text())["rank"] == 0
    assert len(read_metrics(out / "eval.csv")) == 2   # greedy + sampled, once, by rank 0 alone
    # one process may not continue a two-process run
    with pytest.raises(ValueError, match="written by 2 learner processes"):
        train(RLConfig(out=str(out), frames=T * E * WORLD * (UPDATES + 4)), resume=True,
              changed={"out", "frames"})


@pytest.mark.parametrize("actors", [0, 1])
def test_impala_on_two_gloo_processes(tmp_path, actors):
    """IMPALA with a learner per process: in-turn acting (--actors 0) and an actor process each."""
    out = tmp_path / f"imp{actors}"
    done = torchrun(29800 + 100 * actors, *ARGS, "--algo", "impala", "--actors", str(actors),
                    "--out", str(out))
    assert done.returncode == 0, done.stderr[-3000:]
    results = sorted((json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")),
                     key=lambda r: r["rank"])
    assert [r["rank"] for r in results] == [0, 1]
    assert results[0]["weights_sha256"] == results[1]["weights_sha256"]   # gradients averaged every step
    ck = RunDir(out).load()
    assert weights_sha256(ck["model"]) == results[0]["weights_sha256"]
    assert ck["frames"] == T * E * WORLD * UPDATES and ck["updates"] == UPDATES
    rows = read_metrics(out / "metrics.csv")
    assert [int(r["frames"]) for r in rows] == [2 * u * T * E * WORLD for u in range(1, UPDATES // 2 + 1)]
    assert sum(int(float(r["episodes"])) for r in rows) > 0   # finished episodes reach the rows
    assert (out / "policy.pt2").exists() and len(read_metrics(out / "eval.csv")) == 2
