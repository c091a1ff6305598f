"""two-exits-v0: the text decides the safe door, held-out texts are new, truncation is not terminal."""
from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

import ldd_envs
from ldd_envs import exits
from ldd_envs.rollouts import ingest_rollouts, play


def run(env, policy, seeds):
    wins = []
    for s in seeds:
        obs, info = env.reset(seed=s)
        policy.reset(env, seed=s)
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(policy.act(obs, env))
            done = term or trunc
        wins.append(info["won"])
    return np.mean(wins)


@pytest.mark.parametrize("width", [3, 5])
def test_registered_and_the_expert_always_wins_in_width_over_two_steps(width):
    env = ldd_envs.make("two-exits-v0", width=width)
    assert "two-exits-v0" in ldd_envs.env_ids()
    assert run(env, ldd_envs.make_policy("expert", env), range(200)) == 1.0
    ep = play(env, ldd_envs.make_policy("expert", env), seed=0, index=0)
    assert len(ep["actions"]) == width // 2 and ep["rewards"] == [0.0] * (width // 2 - 1) + [1.0]
    assert ep["end"] == "terminated"
    assert ep["episode"]["task"] in exits.texts("train")


def test_the_grid_says_nothing_about_which_door_is_safe():
    env = exits.TwoExitsEnv()
    safe_side = {}
    for s in range(4000):
        obs, _ = env.reset(seed=s)
        key = obs["symbols"].tobytes()
        safe_side.setdefault(key, Counter())[env.safe_col] += 1
        assert obs["task"].split().count(env.safe_colour) == 1
        other = next(c for c in env.doors.values() if exits.COLOURS[c] != env.safe_colour)
        assert exits.COLOURS[other] not in obs["task"].split()
    assert len(safe_side) == 12  # every ordered pair of colours
    # for every grid both doors are safe about equally often, so a text-blind policy wins <= ~1/2
    best_blind = sum(max(c.values()) for c in safe_side.values()) / 4000
    assert best_blind < 0.55
    for c in safe_side.values():
        assert min(c.values()) / sum(c.values()) > 0.35
    # and the random policy is no better
    assert run(env, ldd_envs.make_policy("random", env, seed=0), range(400)) < 0.55


def test_held_out_texts_are_never_seen_in_training_but_use_its_words():
    train, test = set(exits.texts("train")), set(exits.texts("test"))
    assert not train & test and set(exits.texts("dev")) == test
    words = {w for t in train for w in t.split()}
    assert {w for t in test for w in t.split()} <= words
    seen = {s: {exits.TwoExitsEnv(split=s).reset(seed=i)[0]["task"] for i in range(300)}
            for s in exits.SPLITS}
    assert seen["train"] == train and seen["test"] == test and seen["dev"] == test
    a, b = exits.TwoExitsEnv(split="dev"), exits.TwoExitsEnv(split="test")
    assert [a.reset(seed=i)[0]["task"] for i in range(20)] != [b.reset(seed=i)[0]["task"] for i in range(20)]


def test_dynamics_rewards_and_the_time_limit():
    env = exits.TwoExitsEnv(max_steps=3, width=5)
    obs, info = env.reset(seed=5)
    assert obs["symbols"].shape == (3, 5) and obs["symbols"].dtype == np.uint8
    assert obs["symbols"][1, 2] == exits.AGENT and (obs["symbols"][[0, 2]] == exits.WALL).all()
    assert obs["action_mask"].tolist() == [True, False, False, True, True]
    assert env.observation_space.contains(obs)
    for _ in range(2):  # up is a wall: stays; stay stays
        obs, r, term, trunc, info = env.step(1)
        assert (r, term, trunc) == (0.0, False, False) and obs["symbols"][1, 2] == exits.AGENT
    obs, r, term, trunc, info = env.step(0)
    assert (r, term, trunc) == (0.0, False, True)     # time limit: truncated, not terminal
    assert info["reason"] == "timeout" and not info["won"] and not info["lost"]
    with pytest.raises(RuntimeError):
        env.step(0)
    env.reset(seed=5)
    wrong = 4 if env.safe_col == 0 else 3
    env.step(wrong)
    obs, r, term, trunc, info = env.step(wrong)
    assert (r, term, trunc) == (-1.0, True, False) and info["lost"] and info["reason"] == "wrong_door"
    assert (obs["symbols"] != exits.AGENT).all()


def test_seeds_replay():
    a, b = exits.TwoExitsEnv(split="test"), exits.TwoExitsEnv(split="test")
    for s in range(10):
        oa, ob = a.reset(seed=s)[0], b.reset(seed=s)[0]
        assert oa["task"] == ob["task"] and (oa["symbols"] == ob["symbols"]).all()


def test_rollouts_become_a_dataset(tmp_path):
    import ldd_data
    r = ingest_rollouts("two-exits-v0", tmp_path / "ds", 20, policy="expert", progress=False)
    assert r["summary"]["ok"] == 20 and r["summary"]["win_rate"] == 1.0
    ds = ldd_data.open(tmp_path / "ds")
    assert ds.num_steps == 40 and set(ds.episodes["task"].to_pylist()) <= set(exits.texts("train"))


def test_width_sets_the_walk():
    env = exits.TwoExitsEnv(width=7)
    obs, _ = env.reset(seed=1)
    assert obs["symbols"].shape == (3, 7) and env.fields[0].shape == (3, 7)
    assert env.observation_space.contains(obs)
    assert (exits.TwoExitsEnv.fields[0].shape == (3, 3)
            == exits.TwoExitsEnv().reset(seed=0)[0]["symbols"].shape)
    for _ in range(2):
        env.step(exits.ExitsExpert().act(obs, env))
    _, r, term, _, info = env.step(exits.ExitsExpert().act(obs, env))
    assert term and r == 1.0 and info["won"]
    with pytest.raises(ValueError, match="width"):
        exits.TwoExitsEnv(width=4)
