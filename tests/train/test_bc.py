"""``ldd-train bc`` from perfect labels reaches the expert's win rate on ``two-exits-v0``'s held-out
phrasings with the recurrent agent, and its ``agent.pt`` starts ``ldd-train rl --init`` there (the
agent, not a fresh one). Before the policy's bias started at the actions' log-frequencies
(``start_policy``) this clone's loss stayed at ln 2 and it won 0.54 (its core saturated)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

import ldd_data
import ldd_envs
from ldd_data.label import label_dataset
from ldd_envs.rollouts import ingest_rollouts
from ldd_train.loops.bc import start_policy, train_bc
from ldd_train.loops.configs import BcConfig
from ldd_train.models.agent import Agent
from ldd_train.models.base import FieldInfo
from ldd_train.rl.config import RLConfig
from ldd_train.rl.envs import make_env
from ldd_train.rl.learners import train

MODEL = {"recurrent": True, "layers": 2, "hidden": 32, "channels": 16, "emb": 16, "text_emb": 16,
         "text_hidden": 16}


class LoggedLabeller:
    """Perfect labels for an action-free recording: the actions a logged recording of the same episodes
    holds, step for step."""

    def __init__(self, logged):
        self.ds = ldd_data.open(logged)
        self.n_actions, self.identity = 5, {"kind": "logged-copy", "sha256": "0" * 64}

    def label(self, ds, start, stop):
        a = self.ds.steps(start, stop, ["action"])["action"]
        return a, np.where(a >= 0, 1.0, np.nan).astype(np.float32)


def expert_win_rate(episodes: int) -> float:
    """The scripted expert's win rate on the held-out split (it reads the game's state)."""
    env = make_env("two-exits-v0", "test")
    pol = ldd_envs.make_policy("expert", env)
    wins = 0
    for i in range(episodes):
        obs, _ = env.reset(seed=1000 + i)
        pol.reset(env, seed=i)
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(pol.act(obs, env))
            done = term or trunc
        wins += bool(info.get("won"))
    return wins / episodes


@pytest.fixture(scope="module")
def clone(tmp_path_factory):
    torch.set_num_threads(1)
    d = tmp_path_factory.mktemp("bc")
    for name, free in (("logged", False), ("free", True)):
        ingest_rollouts("two-exits-v0", d / name, 400, policy="expert", seed=0, action_free=free)
    a, b = ldd_data.open(d / "logged"), ldd_data.open(d / "free")
    assert np.array_equal(a.steps(0, 50, ["symbols"])["symbols"], b.steps(0, 50, ["symbols"])["symbols"])
    label_dataset(d / "free", "perfect", LoggedLabeller(d / "logged"))
    cfg = BcConfig(dataset=str(d / "free"), labels="perfect", out=str(d / "run"), steps=200, batch_size=32,
                   seq_len=2, lr=5e-3, model_args=dict(MODEL), env="two-exits-v0", env_episodes=50,
                   eval_batches=4, progress=False)
    return d, train_bc(cfg)


def test_bc_from_perfect_labels_reaches_the_expert(clone):
    d, res = clone
    expert = expert_win_rate(50)
    assert expert == 1.0
    assert res["env"]["greedy"]["win_rate"] >= expert - 0.02, res
    assert res["labels"]["name"] == "perfect" and res["held_out"]["action_accuracy"] >= 0.95
    assert (d / "run" / "agent.pt").is_file() and (d / "run" / "checkpoints" / "last").exists()


def test_rl_init_from_the_clone(clone, tmp_path):
    d, res = clone
    cfg = RLConfig(env="two-exits-v0", out=str(tmp_path / "rl"), init=str(d / "run" / "agent.pt"), actors=0,
                   envs_per_actor=4, unroll=2, frames=16, lr=1e-7, eval_episodes=50, eval_envs=10,
                   progress=False, export=False, checkpoint_every=0)
    out = train(cfg)
    assert out["eval"]["greedy"]["win_rate"] >= 0.98, out["eval"]          # the clone plays on
    fresh = train(RLConfig(**{**cfg.__dict__, "init": "none", "out": str(tmp_path / "fresh"),
                              "model_args": dict(MODEL)}))
    assert fresh["eval"]["greedy"]["win_rate"] < 0.8                         # a fresh agent does not


def test_start_policy_puts_the_action_prior_in_the_bias():
    agent = Agent("grid_text", {"grid": FieldInfo("grid", "uint8", (3, 3), classes=4)}, 4, {"hidden": 8})
    freq = start_policy(agent, {1: 5, 2: 3, 7: 100, -1: 9})      # out-of-range actions are not counted
    assert freq == pytest.approx([1 / 12, 6 / 12, 4 / 12, 1 / 12], abs=1e-6)
    assert torch.allclose(agent.policy.fc.bias, torch.tensor(freq).log(), atol=1e-5)
    assert float(agent.policy.fc.weight.abs().max()) > 0.05      # not RL's 0.01-scaled start



def test_rl_init_of_another_game_ends_as_one_error_line(clone, tmp_path):
    from click.testing import CliRunner

    from ldd_train.cli import main
    from ldd_train.config import ConfigError, InputError
    from ldd_train.models.agent_file import load_init
    d, _ = clone
    with pytest.raises(ConfigError, match="the agent has 5 actions, the environment 81"):
        load_init(d / "run" / "agent.pt", 81)      # a usage error: the CLI's one Error: line, exit 2
    with pytest.raises(InputError, match="no agent.pt or teacher.pt there"):
        load_init(tmp_path, 5)
    r = CliRunner().invoke(main, ["rl", "--env", "rtfm-simple-v0", "--init", str(d / "run" / "agent.pt"),
                                  "--out", str(tmp_path / "rl"), "--frames", "16", "--no-progress"])
    assert r.exit_code == 1 and r.output.startswith("Error:") and "other shapes for symbols" in r.output
