"""`ldd-train rl` learners on the toy ``two-exits-v0`` (the task text names the safe door; held-out
phrasings): both learners reach the held-out target, SIGKILL + --resume equals an uninterrupted run,
``ldd`` with alpha_d 0 and no init is ``rl``, truncation bootstraps from the final observation's
value, the exported policy plays through ``ldd_envs.checkpoint``, and a failing actor ends the run."""
from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

import ldd_envs
from ldd_envs.exits import TwoExitsEnv
from ldd_train.models import DynamicsModel, save_teacher
from ldd_train.rl import observations
from ldd_train.rl.acting import AgentActor, Unroller, buffer_specs, new_buffer, transition_targets
from ldd_train.rl.config import RLConfig
from ldd_train.rl.envs import EnvVector, make_env
from ldd_train.rl.experiment import prepare
from ldd_train.rl.impala import ActorError
from ldd_train.rl.learners import evaluate_policy, train
from ldd_train.runs import RunDir, read_metrics

ROOT = Path(__file__).resolve().parents[2]
WALL = {"frames_per_s", "learner_s", "actor_wait_s", "elapsed_s"}
SMALL = {"recurrent": True, "layers": 1, "channels": 16, "hidden": 32, "emb": 16, "text_emb": 16,
         "text_hidden": 16}
LEARN = {"recurrent": False, "layers": 2, "hidden": 64}
WIDE = {"width": 5}   # doors two steps from the start


def toy(out, **kw) -> RLConfig:
    base = dict(env="two-exits-v0", out=str(out), actors=0, envs_per_actor=8, unroll=4, frames=256, lr=3e-3,
                eval_episodes=20, eval_envs=10, log_every=2, checkpoint_every=4, progress=False, export=False,
                model_args=dict(SMALL))
    base.update(kw)
    return RLConfig(**base)


@pytest.fixture(scope="module")
def teacher(tmp_path_factory) -> Path:
    """A teacher file for two-exits (an untrained dynamics model with the env's fields and vocabularies:
    what these tests need is its identity and shape, not its skill)."""
    env = make_env("two-exits-v0", "train", WIDE)
    conv = observations.for_agent(env, seed=0)
    torch.manual_seed(5)
    model = DynamicsModel("grid_text", conv.fields, "symbols", dict(SMALL))
    path = tmp_path_factory.mktemp("teacher") / "teacher.pt"
    save_teacher(model, path, extra={"vocabs": {n: v.to_json() for n, v in conv.vocabs.items()}})
    return path


def final_weights(run: Path) -> dict[str, torch.Tensor]:
    return RunDir(run).load()["model"]


def same_metrics(a: Path, b: Path, name: str = "metrics.csv") -> None:
    ra, rb = read_metrics(a / name), read_metrics(b / name)
    assert len(ra) == len(rb) > 0
    for x, y in zip(ra, rb):
        assert {k: v for k, v in x.items() if k not in WALL} == {k: v for k, v in y.items() if k not in WALL}


# --------------------------------------------------------------------------- learning
@pytest.mark.parametrize("algo,extra", [
    ("impala", dict(frames=12800, unroll=4, envs_per_actor=16)),
    ("ppo", dict(frames=10240, unroll=8, envs_per_actor=16, ppo_epochs=4, ppo_minibatches=1)),
])
def test_learns_two_exits_held_out(tmp_path, algo, extra):
    cfg = toy(tmp_path / algo, algo=algo, model_args=dict(LEARN), eval_episodes=200, eval_envs=50,
              env_args=WIDE, checkpoint_every=0, log_every=20, **extra)
    res = train(cfg)
    greedy = res["eval"]["greedy"]
    assert greedy["episodes"] == 200
    assert greedy["win_rate"] >= 0.99, greedy                 # held-out phrasings, never seen in training
    assert greedy["mean_length"] == pytest.approx(2.0)        # straight to the safe door, 2 steps away
    rows = [r for r in read_metrics(tmp_path / algo) if r["win_rate"] is not None]
    assert rows[0]["win_rate"] < 0.8                          # it did learn: it started near chance
    assert (tmp_path / algo / "eval.csv").is_file() and not (tmp_path / algo / "policy.pt2").exists()


# --------------------------------------------------------------------------- resume
@pytest.mark.parametrize("algo", ["impala", "ppo"])
def test_sigkill_then_resume_equals_uninterrupted(tmp_path, algo):
    frames = 16 * 32   # 16 updates of 4 steps x 8 environments
    whole = toy(tmp_path / "whole", algo=algo, frames=frames, ppo_epochs=2, ppo_minibatches=2)
    train(whole)
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "ldd_train.cli", "rl", "--env", "two-exits-v0", "--out", str(out),
           "--algo", algo, "--actors", "0", "--envs-per-actor", "8", "--unroll", "4", "--frames", str(frames),
           "--lr", "0.003", "--eval-episodes", "20", "--eval-envs", "10", "--log-every", "2",
           "--checkpoint-every", "4", "--ppo-epochs", "2", "--ppo-minibatches", "2", "--no-progress",
           "--no-export",
           "--threads", "1", *sum((["--model-args", f"{k}={str(v).lower()}"] for k, v in SMALL.items()), [])]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if RunDir(out).last_step() is not None and RunDir(out).last_step() >= 4:
            break
        time.sleep(0.02)
    assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    killed_at = RunDir(out).last_step()
    assert 4 <= killed_at < 16 and not (out / "result.json").exists()
    res = train(toy(out, algo=algo, frames=frames, ppo_epochs=2, ppo_minibatches=2), resume=True,
                changed={"out"})
    assert res["updates"] == 16
    same_metrics(tmp_path / "whole", out)
    same_metrics(tmp_path / "whole", out, "eval.csv")
    a, b = final_weights(tmp_path / "whole"), final_weights(out)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_resume_with_changed_settings_is_refused(tmp_path):
    train(toy(tmp_path / "r", frames=64))
    with pytest.raises(ValueError, match=r"lr \(saved 0.003, now 0.01\)"):
        train(toy(tmp_path / "r", frames=128, lr=0.01), resume=True, changed={"lr", "frames"})
    res = train(toy(tmp_path / "r", frames=128), resume=True, changed={"frames"})  # more frames: fine
    assert res["frames"] == 128


# --------------------------------------------------------------------------- methods
def test_ldd_without_distillation_or_init_is_rl(tmp_path, teacher):
    rl = train(toy(tmp_path / "rl", method="rl", teacher=str(teacher), frames=128, env_args=WIDE))
    ldd = train(toy(tmp_path / "ldd", method="ldd", teacher=str(teacher), alpha_d=0.0, init="none",
                    frames=128, env_args=WIDE))
    assert rl["updates"] == ldd["updates"] == 4
    same_metrics(tmp_path / "rl", tmp_path / "ldd")
    a, b = final_weights(tmp_path / "rl"), final_weights(tmp_path / "ldd")
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_ldd_distils_from_a_frozen_teacher(tmp_path, teacher):
    before = hashlib.sha256(teacher.read_bytes()).hexdigest()
    train(toy(tmp_path / "ldd", method="ldd", teacher=str(teacher), frames=128, env_args=WIDE))
    cfg = RunDir(tmp_path / "ldd").read_json("config.json")
    assert cfg["config"]["alpha_d"] == 1.0 and cfg["config"]["init"] == "teacher"   # SILG-game default
    assert cfg["teacher"]["sha256"] == before and cfg["teacher"]["path"] == str(teacher.resolve())
    rows = read_metrics(tmp_path / "ldd")
    assert all(r["distill_loss"] > 0 for r in rows)
    assert hashlib.sha256(teacher.read_bytes()).hexdigest() == before


def test_reward_shaping_runs_with_the_teacher(tmp_path, teacher):
    train(toy(tmp_path / "rw", method="reward", teacher=str(teacher), frames=128, shaping_beta=0.5,
                   env_args=WIDE))
    rows = read_metrics(tmp_path / "rw")
    # an untrained teacher mispredicts cells: the shaping term takes something off every update
    assert all(r["shaping"] > 0 for r in rows) and all(r["distill_loss"] == 0 for r in rows)


def test_method_presets_and_paper_defaults():
    from ldd_train.rl.methods import resolve_method
    m = resolve_method(RLConfig(env="messenger-stage1", method="ldd-no-init"))
    assert (m.init, m.alpha_d, m.optimizer, m.lr, m.entropy_cost) == ("none", 0.01, "adam", 1e-4, 0.05)
    r = resolve_method(RLConfig(env="rtfm-s1-v0", method="ldd-no-distill"))
    assert (r.init, r.alpha_d, r.optimizer, r.lr, r.optim_eps) == ("teacher", 0.0, "rmsprop", 5e-5, 0.01)
    assert resolve_method(RLConfig(env="rtfm-s1-v0", method="ldd")).alpha_d == 1.0
    assert resolve_method(RLConfig(env="rtfm-s1-v0", method="ldd", alpha_d=0.3)).alpha_d == 0.3


# --------------------------------------------------------------------------- truncation
def test_time_limit_truncates_and_bootstraps_from_the_final_value(tmp_path):
    # max_steps=1 in the 5-wide room: no door is reachable in one step, every episode is cut by the time limit
    cfg = toy(tmp_path / "t", env_args={**WIDE, "max_steps": 1}, model_args={**SMALL, "recurrent": False})
    setup = prepare(cfg)
    agent = setup.new_agent()
    envs = EnvVector(cfg.env, 4, "train", cfg.env_args, seed=3, stream=1)
    finals = []
    step = envs.step

    def spy(actions):
        res = step(actions)
        finals.append(dict(res.final_obs))
        return res
    envs.step = spy
    unroller = Unroller(AgentActor(agent, setup.convert, None, torch.Generator().manual_seed(0)), envs, 3)
    unroller.start(0)
    buf = new_buffer(buffer_specs(unroller.obs_t, setup.n_actions, None, None), 3, 4)
    finished = unroller.unroll(buf)
    assert buf["truncated"][:3].all() and not buf["terminated"][:3].any()
    assert len(finished) == 12 and all(e.truncated and not e.won for e in finished)
    with torch.no_grad():
        for t, fin in enumerate(finals):
            assert sorted(fin) == [0, 1, 2, 3]
            want = agent({k: v.unsqueeze(0) for k,
                          v in setup.convert([fin[i] for i in range(4)]).items()}).value[0]
            torch.testing.assert_close(buf["final_value"][t], want)
    rewards, discounts = transition_targets(buf, gamma=0.9)
    assert torch.all(discounts == 0)                                      # the next step is another episode
    torch.testing.assert_close(rewards, 0.9 * buf["final_value"][:3])     # reward 0 + gamma V(final obs)
    # a terminal step is not bootstrapped
    buf["terminated"][1, 2], buf["truncated"][1, 2], buf["reward"][1, 2] = True, False, 1.0
    rewards, discounts = transition_targets(buf, gamma=0.9)
    assert rewards[1, 2] == 1.0 and discounts[1, 2] == 0


# --------------------------------------------------------------------------- export
def test_exported_policy_plays_like_the_agent(tmp_path):
    res = train(toy(tmp_path / "p", frames=256, eval_episodes=30, export=True))
    policy = tmp_path / "p" / "policy.pt2"
    from ldd_envs.checkpoint import CheckpointPolicy
    pol = ldd_envs.make_policy(str(policy), make_env("two-exits-v0", "test"))
    assert isinstance(pol, CheckpointPolicy)
    scored = evaluate_policy(str(policy), "two-exits-v0", episodes=30, n_envs=10, modes=("greedy",))
    # the same 30 held-out episodes, the same (recurrent) agent: the same greedy results
    assert scored["greedy"] == res["eval"]["greedy"]


# --------------------------------------------------------------------------- actor processes
MAIN_PID = os.getpid()


class ActorBreaksExits(TwoExitsEnv):
    """Plays normally in the learner's process, fails in an actor's."""

    def step(self, action):
        if os.getpid() != MAIN_PID and self.t >= 2:
            raise RuntimeError("this environment broke in an actor")
        return super().step(action)


def test_actor_processes_train_and_a_failing_actor_ends_the_run(tmp_path):
    res = train(toy(tmp_path / "a", actors=2, envs_per_actor=4, batch_size=8, frames=320))
    assert res["frames"] >= 320 and read_metrics(tmp_path / "a")[-1]["episodes"] > 0
    ldd_envs.register("actor-breaks-v0", f"{__name__}:ActorBreaksExits")
    t0 = time.time()
    with pytest.raises(ActorError, match="this environment broke in an actor"):
        train(toy(tmp_path / "b", env="actor-breaks-v0", actors=2, envs_per_actor=2, batch_size=4,
                  frames=10_000))
    assert time.time() - t0 < 60
