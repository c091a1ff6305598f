"""RTFM: one test per rule of ldd_envs/rtfm/env.py's docstring, plus the expert's win rate."""
from __future__ import annotations

import numpy as np
import pytest

import ldd_envs
import ldd_envs.rtfm as R
from ldd_envs.rtfm.env import AGENT, EMPTY, ITEM_BASE, MONSTER_BASE, WALL

STAY, UP, DOWN, LEFT, RIGHT = range(5)


def env_at(stage=1, split="train", seed=0, **kw):
    env = R.RtfmEnv(stage=stage, split=split, **kw)
    env.reset(seed=seed)
    return env


def play(env, policy, seed):
    obs, info = env.reset(seed=seed)
    policy.reset(env, seed=seed)
    traj = [(obs["symbols"].copy(), obs["inventory"])]
    done = False
    while not done:
        a = policy.act(obs, env)
        obs, r, done, trunc, info = env.step(a)
        assert not trunc
        traj.append((a, r, obs["symbols"].copy(), obs["inventory"]))
    return traj, info


# ---------------------------------------------------------------- registry, layout, vocabulary
def test_registry_and_expert():
    for eid, stage in (("rtfm-s1-v0", 1), ("rtfm-s2-v0", 2)):
        env = ldd_envs.make(eid, split="test")
        assert isinstance(env, ldd_envs.LddEnv) and env.stage == stage and env.env_id == eid
        assert isinstance(ldd_envs.make_policy("expert", env, seed=1), R.RtfmExpert)


def test_observation_layout_and_vocabulary():
    env = env_at(seed=3)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    sym = obs["symbols"]
    assert sym.dtype == np.uint8 and sym.shape == (6, 6, 2) and R.N_IDS == 103 == len(R.ENTITY_NAMES)
    border = np.ones((6, 6), bool)
    border[1:5, 1:5] = False
    assert (sym[border, 0] == WALL).all() and (sym[..., 1][border] == EMPTY).all()
    layer0 = sym[1:5, 1:5, 0].ravel()
    assert (layer0 == AGENT).sum() == 1 and ((layer0 >= MONSTER_BASE) & (layer0 < ITEM_BASE)).sum() == 2
    assert (sym[1:5, 1:5, 1] >= ITEM_BASE).sum() == 2
    for m in env.monsters:
        name = R.ENTITY_NAMES[sym[m.pos // 6, m.pos % 6, 0]]
        assert name == m.name and name.split()[0] in R.ELEMENTS and name.split()[1] in R.MONSTERS
    for p, it in env.items.items():
        name = R.ENTITY_NAMES[sym[p // 6, p % 6, 1]]
        assert name == it.name and name.split()[0] in R.MODIFIERS and name.split()[1] in R.ITEMS
    words = [" ".join(R.WORDS[w] for w in row if w) for row in R.ENTITY_WORDS]
    assert words[1:] == list(R.ENTITY_NAMES[1:]) and R.NAME_TO_ID["you"] == AGENT
    assert obs["task"].startswith("defeat the ") and obs["task"][11:] in R.GROUPS and obs["inventory"] == ""
    assert env.episode_values() == {"manual": obs["manual"], "task": obs["task"]}
    assert [f.name for f in env.fields] == ["symbols", "inventory"]
    vals = env.step_values(obs)
    assert set(vals) == {"symbols", "inventory"} and vals["symbols"].shape == env.fields[0].shape
    assert info == {"won": False, "lost": False, "reason": None, "steps": 0}
    text = env.render()
    assert isinstance(text, str) and sum(line.startswith("##") for line in text.splitlines()) == 6


def test_manual_states_the_assignment():
    env = env_at(seed=5)
    beats, groups = R.parse_manual(env.manual)
    assert groups == {R.MONSTERS[k]: R.GROUPS[g] for k, g in enumerate(env.kind_map)}
    assert beats == {R.MODIFIERS[m]: R.ELEMENTS[e] for m, e in enumerate(env.mod_map)}
    assert all(s.endswith(" beat " + s.split(" beat ")[1]) for s in env.manual.split(". ") if " beat " in s)
    # the good item beats exactly the target, the bad one exactly the distractor
    for it in env.items.values():
        beaten = env.mod_map[it.modifier]
        assert (beaten == env.target.element) == (it.role == "good")
        assert (beaten == env.distractor.element) == (it.role == "bad")
    assert R.GROUPS[env.kind_map[env.target.kind]] == env.task[11:]
    assert env.kind_map[env.distractor.kind] != env.kind_map[env.target.kind]


def test_action_mask_and_invalid_moves():
    env = env_at(seed=0)
    obs = env.set_positions(agent=(1, 1), target=(4, 4), distractor=(4, 3), good=(3, 3), bad=(3, 4))
    assert obs["action_mask"].tolist() == [True, False, True, False, True]
    obs, r, done, _, _ = env.step(UP)  # into the wall: acts as stay
    assert env.agent_pos == 7 and obs["symbols"][1, 1, 0] == AGENT and not done and r == pytest.approx(-0.01)
    obs, *_ = env.step(RIGHT)
    assert env.agent_pos == 8 and obs["symbols"][1, 1, 0] == EMPTY and obs["symbols"][1, 2, 0] == AGENT


# ---------------------------------------------------------------- items and fights
def test_item_pickup_equips_and_swaps():
    env = env_at(seed=1)
    good = next(it for it in env.items.values() if it.role == "good")
    bad = next(it for it in env.items.values() if it.role == "bad")
    env.set_positions(agent=(1, 1), target=(4, 4), distractor=(4, 1), good=(1, 2), bad=(1, 3))
    obs, *_ = env.step(RIGHT)
    assert obs["inventory"] == good.name
    assert obs["symbols"][1, 2, 1] == EMPTY and obs["symbols"][1, 2, 0] == AGENT
    obs, *_ = env.step(RIGHT)  # onto the bad item: swap, the good one is left under the agent
    assert obs["inventory"] == bad.name and obs["symbols"][1, 3, 1] == good.id
    obs, *_ = env.step(STAY)  # standing on an item does not pick it up again
    assert obs["inventory"] == bad.name
    obs, *_ = env.step(LEFT)
    obs, *_ = env.step(RIGHT)  # re-entering does
    assert obs["inventory"] == good.name and obs["symbols"][1, 3, 1] == bad.id


def _fight(env, item_role, victim_role):
    env.set_positions(agent=(1, 1), target=(3, 3), distractor=(3, 1), good=(1, 2), bad=(2, 1))
    if item_role:
        env.step(RIGHT if item_role == "good" else DOWN)
        env.step(LEFT if item_role == "good" else UP)
        assert env.inventory.role == item_role
    # put the agent right above the victim, the other monster out of the way
    if victim_role == "target":
        env.agent_pos, env.target.pos, env.distractor.pos = 2 * 6 + 3, 3 * 6 + 3, 4 * 6 + 1
    else:
        env.agent_pos, env.target.pos, env.distractor.pos = 2 * 6 + 4, 4 * 6 + 1, 3 * 6 + 4
    taken = (env.agent_pos, env.target.pos, env.distractor.pos)
    env.items = {p: it for p, it in env.items.items() if p not in taken}
    env._rebuild_grid()
    return env.step(DOWN)


@pytest.mark.parametrize("item,victim,reason,reward", [
    ("good", "target", "won", 1.0),
    ("bad", "target", "died", -1.0),
    (None, "target", "died", -1.0),
    ("bad", "distractor", "killed_distractor", -1.0),
    ("good", "distractor", "died", -1.0),
    (None, "distractor", "died", -1.0),
])
def test_monster_is_only_hurt_by_its_weakness(item, victim, reason, reward):
    env = env_at(seed=2)
    obs, r, done, trunc, info = _fight(env, item, victim)
    assert done and not trunc and r == reward and info["reason"] == reason
    assert info["won"] == (reason == "won") and info["lost"] == (reason != "won")
    m = env.target if victim == "target" else env.distractor
    cell = divmod(m.pos, 6)
    if reason == "died":
        assert m.alive and not env.agent_alive and (obs["symbols"][..., 0] == AGENT).sum() == 0
        assert obs["symbols"][cell][0] == m.id
    else:
        assert not m.alive and obs["symbols"][cell][0] == EMPTY
        assert obs["symbols"][2, 3 if victim == "target" else 4, 0] == AGENT
    with pytest.raises(RuntimeError):
        env.step(STAY)


def test_time_penalty_and_timeout():
    env = env_at(seed=4)
    rewards = []
    done, t = False, 0
    while not done:
        _obs, r, done, trunc, info = env.step(STAY)
        rewards.append(r)
        t += 1
    assert t == 80 and info["reason"] == "timeout" and info["lost"] and not info["won"] and not trunc
    assert rewards[:-1] == [-0.01] * 79 and rewards[-1] == -1.0
    env = env_at(seed=4, max_steps=5, time_penalty=0.1)
    out = [env.step(STAY) for _ in range(5)]
    assert [o[1] for o in out] == [-0.1] * 4 + [-1.0] and out[-1][4]["reason"] == "timeout"


# ---------------------------------------------------------------- stage 2
def test_stage1_monsters_never_move():
    env = env_at(stage=1, seed=6)
    env.set_positions(agent=(1, 1), target=(4, 4), distractor=(4, 1), good=(1, 4), bad=(3, 3))
    for a in [STAY] * 20:
        env.step(a)
    assert (env.target.pos, env.distractor.pos) == (28, 25)


def test_stage2_monsters_chase_the_agent():
    env = env_at(stage=2, seed=7, move_prob=1.0)
    env.set_positions(agent=(1, 1), target=(4, 4), distractor=(3, 1), good=(4, 1), bad=(1, 4))
    obs, r, done, _, info = env.step(STAY)
    # the target steps one cell closer; the distractor (distance 2) too
    assert env.target.pos in (3 * 6 + 4, 4 * 6 + 3) and env.distractor.pos == 2 * 6 + 1 and not done
    assert obs["symbols"][divmod(env.target.pos, 6)][0] == env.target.id
    obs, r, done, _, info = env.step(STAY)  # the adjacent distractor attacks the unarmed agent
    assert done and info["reason"] == "died" and r == -1.0


def test_stage2_move_prob_and_items_under_monsters():
    env = env_at(stage=2, seed=8, move_prob=0.0)
    env.set_positions(agent=(1, 1), target=(4, 4), distractor=(4, 1), good=(1, 4), bad=(3, 3))
    for _ in range(10):
        env.step(STAY)
    assert (env.target.pos, env.distractor.pos) == (28, 25)
    env = env_at(stage=2, seed=8, move_prob=1.0)
    env.set_positions(agent=(1, 1), target=(3, 1), distractor=(4, 4), good=(1, 4), bad=(2, 1))
    obs, _r, done, _, info = env.step(STAY)  # the only closer cell of the target holds the bad item
    assert not done and env.target.pos == 2 * 6 + 1
    assert obs["symbols"][2, 1, 0] == env.target.id and obs["symbols"][2, 1, 1] == env.items[13].id
    obs, _r, done, _, info = env.step(STAY)  # target (moving first) attacks the unarmed agent
    assert done and info["reason"] == "died" and env.target.pos == 13 and obs["symbols"][2, 1, 1] >= ITEM_BASE


def test_stage2_target_attacking_an_armed_agent_dies():
    env = env_at(stage=2, seed=9, move_prob=1.0)
    env.set_positions(agent=(1, 1), target=(4, 4), distractor=(4, 1), good=(1, 2), bad=(4, 3))
    env.step(RIGHT)
    assert env.inventory.role == "good"
    env.distractor.pos = 4 * 6 + 1
    env.target.pos = 2 * 6 + 2
    env._rebuild_grid()
    _obs, r, done, _, info = env.step(STAY)
    assert done and info["won"] and info["reason"] == "won" and r == 1.0 and not env.target.alive


# ---------------------------------------------------------------- splits and determinism
def test_splits_are_disjoint_and_deterministic():
    tr_mods, tr_kinds = R.POOLS["train"]
    ev_mods, ev_kinds = R.POOLS["eval"]
    assert len(tr_mods) == len(ev_mods) > 1 and len(tr_kinds) > 1 and len(ev_kinds) >= 1
    train_facts = set().union(*(R.facts(m, k) for m in tr_mods for k in tr_kinds[:3])) | \
        set().union(*(R.facts(tr_mods[0], k) for k in tr_kinds))
    eval_facts = set().union(*(R.facts(m, k) for m in ev_mods for k in ev_kinds))
    mod_train = {(m, e) for mm in tr_mods for m, e in enumerate(mm)}
    mod_eval = {(m, e) for mm in ev_mods for m, e in enumerate(mm)}
    kind_train = {(k, g) for kk in tr_kinds for k, g in enumerate(kk)}
    kind_eval = {(k, g) for kk in ev_kinds for k, g in enumerate(kk)}
    assert not (mod_train & mod_eval) and not (kind_train & kind_eval) and not (train_facts & eval_facts)
    assert R.env._pools() == R.POOLS  # regenerated identically
    # and on played episodes: no manual sentence fact of dev/test appears in train manuals
    def seen(split):
        out = set()
        for s in range(100):
            beats, groups = R.parse_manual(env_at(split=split, seed=s).manual)
            out |= {f"{m} beat {e}" for m, e in beats.items()} | {f"{k} are {g}" for k, g in groups.items()}
        return out
    tr = seen("train")
    assert not tr & seen("dev") and not tr & seen("test")
    with pytest.raises(ValueError):
        R.RtfmEnv(split="valid")


@pytest.mark.parametrize("stage", [1, 2])
def test_identical_seeds_identical_trajectories(stage):
    env_a, env_b = R.RtfmEnv(stage=stage, split="test"), R.RtfmEnv(stage=stage, split="test")
    for seed in range(20):
        ta, ia = play(env_a, ldd_envs.RandomPolicy(seed), seed)
        tb, ib = play(env_b, ldd_envs.RandomPolicy(seed), seed)
        assert ia == ib and env_a.manual == env_b.manual and len(ta) == len(tb)
        for x, y in zip(ta, tb):
            assert all(np.array_equal(u, v) for u, v in zip(x, y))
    dev, test = env_at(stage, "dev", 0), env_at(stage, "test", 0)
    assert (dev.manual, dev.agent_pos) != (test.manual, test.agent_pos)


# ---------------------------------------------------------------- expert
def _win_rate(stage, split, policy_name, n):
    env = ldd_envs.make(f"rtfm-s{stage}-v0", split=split)
    pol = ldd_envs.make_policy(policy_name, env, seed=0)
    wins = 0
    for seed in range(n):
        _, info = play(env, pol, seed)
        wins += info["won"]
    return wins / n


def test_expert_wins_stage1_test():
    rate = _win_rate(1, "test", "expert", 500)
    assert rate >= 0.95, rate
    assert _win_rate(1, "test", "random", 200) < 0.3


def test_expert_beats_random_stage2():
    assert _win_rate(2, "test", "expert", 200) >= 0.7
    assert _win_rate(2, "test", "random", 200) < 0.2
