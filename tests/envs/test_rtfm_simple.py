"""rtfm-simple-v0 (upstream GroupsSimpleStationary): vocabulary, whole-assignment split, manual order,
item rule, rewards and step limit, the expert; and the cell_words observation of every RTFM id."""
from __future__ import annotations

import itertools

import numpy as np
import pytest

import ldd_envs
import ldd_envs.rtfm as R
from ldd_envs.rtfm.env import CELL_WORDS_FIELD, WORDS_MARK

STAY, UP, DOWN, LEFT, RIGHT = range(5)


def simple(split="train", seed=0, **kw):
    env = ldd_envs.make("rtfm-simple-v0", split=split, **kw)
    env.reset(seed=seed)
    return env


def test_registered_with_upstream_settings():
    env = simple()
    assert isinstance(env, R.RtfmSimpleEnv) and env.stage == 1 and env.words
    assert (env.max_steps, env.time_penalty, env.swap_items) == (81, 0.02, False)
    assert isinstance(ldd_envs.make_policy("expert", env), R.RtfmExpert)
    assert "cell_words" in [f.name for f in env.fields]
    assert "cell_words" not in [f.name for f in ldd_envs.make("rtfm-s1-v0").fields]


def test_vocabulary_three_monsters_four_modifiers():
    kinds, mods, elements = set(), set(), set()
    for split in ("train", "test"):
        env = simple(split)
        for s in range(300):
            env.reset(seed=s)
            for m in env.monsters:
                kinds.add(m.kind)
                elements.add(m.element)
            mods.update(it.modifier for it in env.items.values())
            beats, groups = R.parse_manual(env.manual)
            assert sorted(beats) == sorted(R.MODIFIERS[:4]) and sorted(groups) == sorted(R.MONSTERS[:3])
            assert sorted(beats.values()) == sorted(R.ELEMENTS)
            assert sorted(groups.values()) == sorted(R.GROUPS)
    assert kinds == {0, 1, 2} and mods == {0, 1, 2, 3} and elements == {0, 1, 2, 3}


def test_manual_in_upstream_fixed_order():
    env = simple(seed=5)
    sents = [s.strip() + "." for s in env.manual.split(".") if s.strip()]
    assert len(sents) == 7
    beat_elems = [s.split(" beat ")[1][:-1] for s in sents[:4]]
    group_names = [s.split(" are ")[1][:-1] for s in sents[4:]]
    assert beat_elems == list(R.ELEMENTS) and group_names == sorted(R.GROUPS)
    assert env.task.startswith("defeat the ") and env.task[len("defeat the "):] in R.GROUPS


def test_split_is_whole_assignments_disjoint_half_and_half():
    train, ev = R.ASSIGNMENTS["train"], R.ASSIGNMENTS["eval"]
    every = {(m, k) for k in itertools.permutations(range(3)) for m in itertools.permutations(range(4))}
    assert len(train) == len(ev) == 72 and set(train).isdisjoint(ev) and set(train) | set(ev) == every
    # an episode's manual is exactly one assignment of its split's half, and train sees all of its half
    seen = {}
    for split in ("train", "dev", "test"):
        env = simple(split)
        seen[split] = set()
        for s in range(1500):
            env.reset(seed=s)
            beats, groups = R.parse_manual(env.manual)
            a = (tuple(R.ELEMENTS.index(beats[m]) for m in R.MODIFIERS[:4]),
                 tuple(R.GROUPS.index(groups[k]) for k in R.MONSTERS[:3]))
            assert a == (env.mod_map, env.kind_map)
            seen[split].add(a)
    assert seen["train"] == set(train)
    assert seen["dev"] <= set(ev) and seen["test"] <= set(ev) and len(seen["test"]) == 72
    # single facts recur across the halves (unlike rtfm-s1-v0's fact-level split)
    assert R.facts(*train[0]) & set().union(*(R.facts(*a) for a in ev))


def test_rewards_and_the_81_step_limit():
    env = simple(seed=1)
    env.set_positions(agent=(1, 1), target=(4, 4), distractor=(4, 1), good=(1, 4), bad=(3, 3))
    rewards = []
    done = False
    while not done:
        _, r, done, trunc, info = env.step(STAY)
        rewards.append(r)
        assert not trunc
    assert len(rewards) == 81 and rewards[:-1] == [-0.02] * 80 and rewards[-1] == -1.0
    assert info["reason"] == "timeout"


def test_item_pickup_replaces_the_held_one():
    env = simple(seed=2)
    env.set_positions(agent=(1, 1), target=(4, 4), distractor=(4, 1), good=(1, 2), bad=(1, 3))
    env.step(RIGHT)
    assert env.inventory.role == "good" and set(env.items) == {9}
    obs, *_ = env.step(RIGHT)
    assert env.inventory.role == "bad" and env.items == {} and obs["symbols"][1, 2, 1] == 0


def test_expert_wins_on_test():
    env = ldd_envs.make("rtfm-simple-v0", split="test")
    pol = ldd_envs.make_policy("expert", env)
    wins, n = 0, 500
    for s in range(n):
        obs, _ = env.reset(seed=s)
        pol.reset(env)
        done = False
        while not done:
            obs, r, done, _, info = env.step(pol.act(obs, env))
        wins += info["won"]
    assert wins / n >= 0.99


def _names(env, r, c):
    occ, flr = env._grid[r, c]
    return " ".join(n for n in (R.ENTITY_NAMES[occ], R.ENTITY_NAMES[flr]) if n)


@pytest.mark.parametrize("eid", ["rtfm-simple-v0", "rtfm-s1-v0", "rtfm-s2-v0"])
def test_cell_words_are_the_entity_names(eid):
    env = ldd_envs.make(eid, split="train", words=True)
    pol = ldd_envs.make_policy("random", env, seed=0)
    space = env.observation_space["cell_words"]
    stacked = 0
    for s in range(20):
        obs, _ = env.reset(seed=s)
        done = False
        while True:
            cw = obs["cell_words"]
            assert space.contains(cw) and cw.shape == (6, 6, R.NAME_TOKENS)
            for r in range(6):
                for c in range(6):
                    assert " ".join(R.WORDS[w] for w in cw[r, c] if w) == _names(env, r, c)
                    ids = list(cw[r, c])
                    assert ids == sorted(ids, key=lambda w: w == 0)      # packed left
            stacked += int(((obs["symbols"][..., 0] > 0) & (obs["symbols"][..., 1] > 0)).sum())
            if done:
                break
            obs, _, done, _, _ = env.step(pol.act(obs, env))
    if eid != "rtfm-simple-v0":
        assert stacked > 0       # cells with an occupant on an item were checked too


def test_words_vocabulary_covers_the_text_and_is_in_the_field():
    env = simple(seed=3)
    words = set(R.WORDS)
    for s in range(50):
        env.reset(seed=s)
        for text in (env.manual, env.task):
            assert set(text.replace(",", " ").replace(".", " ").split()) <= words
    assert len(set(R.WORDS)) == len(R.WORDS) and R.WORDS[0] == "<pad>"
    assert CELL_WORDS_FIELD.description.split(WORDS_MARK)[1].split() == list(R.WORDS)
    assert np.array_equal(R.cell_words(env._obs()["symbols"]), env._obs()["cell_words"])


def test_recorded_dataset_has_the_cell_words(tmp_path):
    import ldd_data
    from ldd_envs.rollouts import ingest_rollouts
    r = ingest_rollouts("rtfm-simple-v0", tmp_path / "ds", 4, policy="random", split="dev", progress=False)
    assert r["summary"]["win_rate"] is not None
    ds = ldd_data.open(tmp_path / "ds")
    spec = {f.name: f for f in ds.fields}["cell_words"]
    assert (spec.dtype, spec.shape) == ("uint8", (6, 6, R.NAME_TOKENS))
    assert spec.description.split(WORDS_MARK)[1].split() == list(R.WORDS)
    steps = ds.steps(0, ds.num_steps, ["symbols", "cell_words"])
    assert ds.num_steps > 8 and np.array_equal(steps["cell_words"], R.cell_words(steps["symbols"]))
    assert set(ds.episodes["split"].to_pylist()) == {"dev"}
