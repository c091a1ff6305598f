"""Messenger stages 1 and 2: rules, splits, manuals, determinism and the scripted expert."""
import json
import re
from pathlib import Path

import numpy as np
import pytest

import ldd_envs
import ldd_envs.messenger  # noqa: F401  (registers the ids)
from ldd_envs.base import RandomPolicy
from ldd_envs.messenger import ENTITY_ID, ENTITY_NAMES, MessengerEnv, MessengerExpert, load_games
from ldd_envs.messenger.text import MOVEMENT_PHRASES, ROLE_PHRASES, SYNONYMS, GeneratedText, make_manual

DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "messenger"
needs_data = pytest.mark.skipif(not (DATA / "games.json").exists(),
                                reason=f"original Messenger data not found at {DATA}")
STAY, UP, DOWN, LEFT, RIGHT = range(5)


def place(env, agent, has_message=False, **roles):
    """Put the agent and entities where a test wants them: role=(pos, movement)."""
    env.agent, env.has_message = agent, has_message
    for e in env.entities:
        e.pos, e.movement = roles.get(e.role, (e.pos, e.movement))
        e.alive = True
    return env._obs()


def far(env, *roles):
    """Park the named roles in far corners so they do not interfere."""
    corners = [(9, 9), (9, 0), (0, 9)]
    return {r: (corners[i], "immovable") for i, r in enumerate(roles)}


def test_registry_observation_and_fields():
    assert {"messenger-stage1", "messenger-stage2"} <= set(ldd_envs.REGISTRY)
    for env_id in ("messenger-stage1", "messenger-stage2"):
        env = ldd_envs.make(env_id)
        obs, info = env.reset(seed=3)
        assert set(obs) == {"symbols", "manual", "action_mask"}
        assert {f.name for f in env.fields} == {"symbols"}
        assert set(env.step_values(obs)) == {"symbols"}
        s = obs["symbols"]
        assert s.shape == (10, 10, 3) and s.dtype == np.uint8 and obs["action_mask"].dtype == bool
        assert obs["action_mask"].shape == (5,) and obs["action_mask"][STAY]
        assert sorted(s[..., 0][s[..., 0] > 0].tolist()) == sorted(ENTITY_ID[n] for n in env.game)
        assert ((s[..., 1] == 15).sum() + (s[..., 2] == 16).sum()) == 1
        assert env.episode_values() == {"manual": obs["manual"]} and len(env.manual_sentences) == 3
        assert info["won"] is False and info["lost"] is False and info["reason"] is None
        grid = env.render().splitlines()
        assert all(len(row) == 10 for row in grid[:10]) and ("@" in env.render() or "&" in env.render())
        assert isinstance(ldd_envs.make_policy("expert", env, seed=0), MessengerExpert)


def test_stage1_layout_and_message_start_probability():
    env = MessengerEnv(stage=1)
    with_msg = 0
    for seed in range(400):
        env.reset(seed=seed)
        assert env.agent == (5, 5) and all(e.movement == "immovable" for e in env.entities)
        assert {e.pos for e in env.entities} < {(3, 5), (5, 3), (5, 7), (7, 5)}
        with_msg += env.has_message
    assert 0.14 < with_msg / 400 < 0.26  # message_prob 0.2


def test_stage1_contacts():
    env = MessengerEnv(stage=1)
    cases = [(False, "message", 1.0, True, "message"), (True, "goal", 1.0, True, "delivered"),
             (False, "goal", -1.0, False, "goal_without_message"),
             (True, "message", -1.0, False, "message_twice"),
             (False, "enemy", -1.0, False, "enemy"), (True, "enemy", -1.0, False, "enemy")]
    for has, role, reward, won, reason in cases:
        env.reset(seed=0)
        others = far(env, *[r for r in ("enemy", "message", "goal") if r != role])
        obs = place(env, (5, 5), has, **{role: ((4, 5), "immovable")}, **others)
        obs, r, term, trunc, info = env.step(UP)
        assert ((r, term, trunc, info["won"], info["lost"], info["reason"])
                == (reward, True, False, won, not won, reason))


def test_stage2_pickup_then_delivery():
    env = MessengerEnv(stage=2)
    env.reset(seed=1)
    place(env, (5, 5), message=((5, 6), "immovable"), goal=((5, 8), "immovable"), enemy=((0, 0), "immovable"))
    obs, r, term, trunc, info = env.step(RIGHT)
    assert (r, term, info["has_message"]) == (0.5, False, True) and not env.entity("message").alive
    assert (obs["symbols"][5, 6, 2], obs["symbols"][5, 6, 1]) == (16, 0)  # agent with message channel
    assert ENTITY_ID[env.entity("message").name] not in obs["symbols"][..., 0]  # the message is gone
    obs, r, term, trunc, info = env.step(RIGHT)
    assert (r, term) == (0.0, False)
    obs, r, term, trunc, info = env.step(RIGHT)
    assert (r, term, trunc, info["won"], info["reason"]) == (1.0, True, False, True, "delivered")
    with pytest.raises(RuntimeError):
        env.step(STAY)


@pytest.mark.parametrize("role,has,reason", [("enemy", False, "enemy"), ("enemy", True, "enemy"),
                                             ("goal", False, "goal_without_message")])
def test_stage2_losses(role, has, reason):
    env = MessengerEnv(stage=2)
    env.reset(seed=2)
    others = far(env, *[r for r in ("enemy", "message", "goal") if r != role])
    place(env, (5, 5), has, **{role: ((6, 5), "immovable")}, **others)
    if has:
        env.entity("message").alive = False
    obs, r, term, trunc, info = env.step(DOWN)
    assert (r, term, info["lost"], info["won"], info["reason"]) == (-1.0, True, True, False, reason)


def test_stage2_entity_moving_onto_agent_touches_it():
    env = MessengerEnv(stage=2, speed=1.0)
    env.reset(seed=4)
    place(env, (5, 5), enemy=((5, 7), "chaser"), message=((0, 0), "immovable"), goal=((9, 9), "immovable"))
    _, r, term, _, info = env.step(RIGHT)  # agent to (5,6), the chaser steps onto it
    assert (r, term, info["reason"]) == (-1.0, True, "enemy")


def test_movement_types_and_speed():
    env = MessengerEnv(stage=2, speed=1.0)
    env.reset(seed=5)
    place(env, (0, 0), enemy=((6, 6), "chaser"), message=((3, 3), "fleeing"), goal=((9, 0), "immovable"))
    prev = {e.role: e.pos for e in env.entities}
    for _ in range(3):
        env.step(STAY)
        now = {e.role: e.pos for e in env.entities}
        assert sum(abs(a - b) for a, b in zip(now["enemy"], env.agent)) == \
            sum(abs(a - b) for a, b in zip(prev["enemy"], env.agent)) - 1  # chaser approaches by one
        assert sum(now["message"]) > sum(prev["message"]) or now["message"] == (9, 9)  # fleeing moves away
        assert now["goal"] == (9, 0)  # immovable stays
        prev = now
    # speed 0.5: a moving entity moves on about half the steps
    env = MessengerEnv(stage=2)
    env.reset(seed=6)
    moved = {"chaser": 0, "fleeing": 0}
    n = 1500
    for _ in range(n):
        place(env, (0, 0), enemy=((6, 6), "chaser"), message=((4, 4), "fleeing"), goal=((9, 0), "immovable"))
        env._move_entities()
        moved["chaser"] += env.entity("enemy").pos != (6, 6)
        moved["fleeing"] += env.entity("message").pos != (4, 4)
        assert env.entity("goal").pos == (9, 0)
    for k, v in moved.items():
        assert abs(v / n - 0.5) < 0.05, (k, v / n)


def test_fleeing_stays_in_corner_and_entities_never_overlap():
    env = MessengerEnv(stage=2, speed=1.0)
    env.reset(seed=7)
    place(env, (7, 7), message=((9, 9), "fleeing"), enemy=((0, 0), "immovable"), goal=((0, 9), "immovable"))
    assert env.entity_move(env.entity("message"), env.np_random) == (9, 9)
    rng = np.random.default_rng(0)
    for seed in range(100):
        env.reset(seed=seed)
        for _ in range(30):
            _, _, term, trunc, _ = env.step(int(rng.integers(5)))
            alive = [e.pos for e in env.entities if e.alive]
            assert len(set(alive)) == len(alive)
            if term or trunc:
                break


@pytest.mark.parametrize("stage,limit", [(1, 4), (2, 64)])
def test_timeout(stage, limit):
    env = MessengerEnv(stage=stage)
    env.reset(seed=8)
    place(env, (5, 5), **far(env, "enemy", "message", "goal"))
    for t in range(1, limit + 1):
        _, r, term, trunc, info = env.step(STAY)
        assert not term and trunc == (t == limit)
    assert (r, info["lost"], info["won"], info["reason"]) == (-1.0, True, False, "timeout")


@needs_data
def test_split_role_assignments_match_games_json():
    games = json.loads((DATA / "games.json").read_text())
    want = {"train": games["train_multi_comb"] + games["train_single_comb"],
            "train_mc": games["train_multi_comb"], "train_sc": games["train_single_comb"],
            "val": games["val"], "test": games["test"]}
    for split, triples in want.items():
        assert load_games(split, DATA / "games.json") == [tuple(t) for t in triples]
        env = MessengerEnv(stage=2, split=split, text_path=str(DATA))
        seen = set()
        for seed in range(600):
            env.reset(seed=seed)
            seen.add(env.game)
            assert {e.role: e.name for e in env.entities} == dict(zip(("enemy", "message", "goal"), env.game))
        assert seen <= {tuple(t) for t in triples} and len(seen) >= min(len(triples), 30)


def test_fallback_splits_are_disjoint():
    splits = {s: set(load_games(s)) for s in ("train", "val", "test")}
    assert len(splits["test"]) == len(splits["val"]) == 32 and len(splits["train"]) == 1320 - 64
    assert not (splits["train"] & splits["test"]) and not (splits["val"] & splits["test"])


def test_identical_seeds_identical_trajectories():
    def trajectory(stage, seed):
        env = MessengerEnv(stage=stage)
        pol = RandomPolicy(seed)
        obs, _ = env.reset(seed=seed)
        out = [(obs["symbols"].tobytes(), obs["manual"])]
        done = False
        while not done:
            obs, r, term, trunc, info = env.step(pol.act(obs, env))
            out.append((obs["symbols"].tobytes(), r, info["reason"]))
            done = term or trunc
        return out

    for stage in (1, 2):
        assert trajectory(stage, 11) == trajectory(stage, 11)
        assert trajectory(stage, 11) != trajectory(stage, 12)


def test_generated_descriptions():
    for entity, syns in SYNONYMS.items():
        assert len(syns) >= 2
        for s in syns:  # synonyms are unique to their entity and never say any entity's name
            assert not any(n in s for n in ENTITY_NAMES)
            assert not any(s == t for e, ts in SYNONYMS.items() if e != entity for t in ts)
    gen, rng = GeneratedText(), np.random.default_rng(0)
    roles = ("enemy", "message", "goal")
    no_move, n = 0, 0
    for i in range(3000):
        entity = ENTITY_NAMES[i % 12]
        role, move = roles[i % 3], ("chaser", "fleeing", "immovable")[(i // 3) % 3]
        s = gen.sentence(rng, entity, role, move).lower()
        assert not any(re.search(name, s) for name in ENTITY_NAMES), s
        assert any(syn in s for syn in SYNONYMS[entity]) and any(p in s for p in ROLE_PHRASES[role])
        has_move = any(p in s for p in MOVEMENT_PHRASES[move])
        assert not any(p in s for m, ps in MOVEMENT_PHRASES.items() if m != move for p in ps)
        no_move += not has_move
        n += 1
    assert abs(no_move / n - 0.15) < 0.03
    manual = make_manual(gen, rng, ("dog", "ball", "queen"), ("chaser", "fleeing", "immovable"))
    assert len(manual) == 3 and [any(x in m.lower() for m in manual for x in SYNONYMS[e])
                                 for e in ("dog", "ball", "queen")] == [True] * 3


@needs_data
def test_crowd_sentences_come_from_the_text_files():
    for split, fname in (("train", "text_train.json"), ("test", "text_test.json")):
        texts = json.loads((DATA / fname).read_text())
        env = MessengerEnv(stage=2, split=split, text_path=str(DATA))
        unknown = total = 0
        for seed in range(300):
            env.reset(seed=seed)
            for sent in env.manual_sentences:
                hits = [(e.role, e.movement, m) for e in env.entities for m in (e.movement, "unknown")
                        if sent in texts[e.name][e.role][m]]
                assert hits, sent
                unknown += all(h[2] == "unknown" for h in hits)
                total += 1
            assert env.manual == " ".join(env.manual_sentences)
        assert 0.08 < unknown / total < 0.22


def win_rate(env, pol, n: int) -> float:
    """``pol``'s win rate over the episodes seeded 0..n-1 of ``env``."""
    wins = 0
    for seed in range(n):
        obs, info = env.reset(seed=seed)
        done = False
        while not done:
            obs, r, term, trunc, info = env.step(pol.act(obs, env))
            done = term or trunc
        wins += info["won"]
    return wins / n


def _win_rate(stage, policy, n, split="test"):
    pol = MessengerExpert(seed=0) if policy == "expert" else RandomPolicy(0)
    return win_rate(MessengerEnv(stage=stage, split=split), pol, n)


@pytest.mark.parametrize("stage", [1, 2])
def test_expert_win_rate(stage):
    rate = _win_rate(stage, "expert", 500)
    assert rate >= 0.95, rate
    assert _win_rate(stage, "random", 200) < 0.2
