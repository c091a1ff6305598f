"""Messenger as upstream runs it: level files, variants per split, half/half training games, timeout -1."""
import json
import re
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

import ldd_envs
import ldd_envs.messenger  # noqa: F401  (registers the ids)
from ldd_envs.messenger import ENTITY_ID, MessengerEnv, load_levels
from ldd_envs.messenger.levels import read_start_state, read_variant
from tests.envs.test_messenger import win_rate

DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "messenger"
VGDL = DATA / "vgdl"
needs_data = pytest.mark.skipif(not (VGDL / "stage_2").is_dir() or not (DATA / "games.json").exists(),
                                reason=f"original Messenger level files not found at {VGDL}")
STAY, UP, DOWN, LEFT, RIGHT = range(5)
ROLE_CHAR = {"enemy": "E", "message": "M", "goal": "G"}


def file_cells(path: Path) -> dict[str, tuple[int, int]]:
    """Where each character of a start-state file is, read here independently of levels.py."""
    out = {}
    for y, row in enumerate(path.read_text().splitlines()):
        for x, ch in enumerate(row):
            if ch != ".":
                out[ch] = (y, x)
    return out


def file_movements(path: Path) -> dict[str, str]:
    text = path.read_text()
    return {r: re.search(rf"^\s*{r} > (\w+)", text, re.M).group(1).lower()
            for r in ("enemy", "message", "goal")}


@needs_data
def test_start_state_reproduces_the_file():
    env = ldd_envs.make("messenger-stage2-upstream", split="train", text_path=str(DATA))
    seen = set()
    for seed in range(200):
        obs, info = env.reset(seed=seed)
        assert info["layout"] == "levels"
        cells = file_cells(VGDL / "stage_2" / "init_states" / f"{info['init_state']}.txt")
        assert env.agent == cells["X"] and not env.has_message
        assert obs["symbols"][cells["X"]][1] == 15
        for e in env.entities:
            assert e.pos == cells[ROLE_CHAR[e.role]]
            assert obs["symbols"][e.pos][0] == ENTITY_ID[e.name]
        assert (obs["symbols"][..., 0] > 0).sum() == 3
        seen.add(info["init_state"])
    assert len(seen) == 24


@needs_data
@pytest.mark.parametrize("split,folder,count", [("train", "stage_2", 6), ("val", "stage_2", 6),
                                                ("test", "stage_2_nd", 27)])
def test_variant_sets_each_roles_movement(split, folder, count):
    env = ldd_envs.make("messenger-stage2-upstream", split=split, text_path=str(DATA))
    assert env.levels.folder.name == folder and len(env.levels.variants) == count
    seen = Counter()
    for seed in range(600):
        _, info = env.reset(seed=seed)
        want = file_movements(VGDL / folder / "variants" / f"{info['variant']}.txt")
        assert info["movements"] == want
        assert {e.role: e.movement for e in env.entities} == want
        assert all(e.speed == 0.5 for e in env.entities)
        seen[info["variant"]] += 1
    assert len(seen) == count
    combos = {tuple(load_levels(VGDL, split).variants[i].movements) for i in range(count)}
    if split == "test":  # new dynamics: every combination, repeats allowed
        assert len(combos) == 27 and ("chaser", "chaser", "chaser") in combos
    else:                # training dynamics: three different types
        assert all(len(set(c)) == 3 for c in combos) and len(combos) == 6


@needs_data
def test_variant_movement_is_what_the_entities_do():
    env = ldd_envs.make("messenger-stage2-upstream", split="test", text_path=str(DATA), speed=1.0)
    env.reset(seed=0)
    chaser = next(v for v in env.levels.variants if v.movements == ("chaser", "immovable", "immovable"))
    for seed in range(400):
        env.reset(seed=seed)
        if env.variant == chaser:
            break
    enemy, goal = env.entity("enemy"), env.entity("goal")
    d0, g0 = abs(enemy.pos[0] - env.agent[0]) + abs(enemy.pos[1] - env.agent[1]), goal.pos
    moved = 0
    for _ in range(20):  # speed 0.5 from the file: the chaser closes in on about half of the steps
        env._move_entities()
        d = abs(enemy.pos[0] - env.agent[0]) + abs(enemy.pos[1] - env.agent[1])
        moved += d < d0
        assert d <= d0 and goal.pos == g0
        d0 = d
        if d <= 1:
            break
    assert moved >= 1


def test_vgdl_movement_rule():
    """py-vgdl's Chaser/Fleeing: a direction that closes in / gets away, off-grid picks are stepped back."""
    env = ldd_envs.make("messenger-stage2-upstream")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    fleer, chaser, goal = env.entity("message"), env.entity("enemy"), env.entity("goal")
    goal.pos = (0, 0)
    fleer.movement, chaser.movement = "fleeing", "chaser"
    env.agent, fleer.pos, chaser.pos = (7, 7), (9, 9), (3, 3)
    assert {env.entity_move(fleer, rng) for _ in range(50)} == {(9, 9)}    # away = off the grid: stays
    env.agent, fleer.pos = (5, 7), (5, 5)
    assert {env.entity_move(fleer, rng) for _ in range(80)} == {(4, 5), (5, 4), (6, 5)}
    # a chaser whose only closing-in cell is taken stays (our rule side-steps to the best free cell)
    env.agent, chaser.pos, fleer.pos = (0, 5), (0, 7), (0, 6)
    assert {env.entity_move(chaser, rng) for _ in range(50)} == {(0, 7)}
    old = MessengerEnv(stage=2)
    old.reset(seed=0)
    old.entities = env.entities
    old.agent = env.agent
    assert {old.entity_move(chaser, rng) for _ in range(50)} == {(1, 7), (0, 8)}


@needs_data
def test_train_games_half_single_half_multi_combination():
    games = json.loads((DATA / "games.json").read_text())
    sc, mc = ({tuple(g) for g in games[k]} for k in ("train_single_comb", "train_multi_comb"))
    env = ldd_envs.make("messenger-stage2-upstream", split="train", text_path=str(DATA))
    pools = Counter()
    n = 10_000
    for seed in range(n):
        env.reset(seed=seed)
        pools[env.pool] += 1
        assert env.game in (sc if env.pool == "train_single_comb" else mc)
    # binomial(10000, 0.5): sd 50; the union-uniform rule would give len(sc)/(len(sc)+len(mc)) singles
    assert abs(pools["train_single_comb"] - n / 2) < 250, pools
    assert len(sc) / (len(sc) + len(mc)) < 0.4  # so the two rules are far apart on this data
    old = ldd_envs.make("messenger-stage2", split="train", text_path=str(DATA))
    singles = 0
    for seed in range(2000):
        old.reset(seed=seed)
        singles += old.game in sc
    assert abs(singles / 2000 - len(sc) / (len(sc) + len(mc))) < 0.05


def _park(env, has_message=False):
    env.agent, env.has_message = (5, 5), has_message
    for e, pos in zip(env.entities, [(9, 9), (0, 0), (0, 9)]):
        e.pos, e.movement, e.alive = pos, "immovable", True


@pytest.mark.parametrize("env_id,limit", [("messenger-stage1-upstream", 4),
                                          ("messenger-stage2-upstream", 64)])
def test_timeout_replaces_the_last_reward(env_id, limit):
    env = ldd_envs.make(env_id)
    env.reset(seed=1)
    _park(env)
    for t in range(1, limit + 1):
        _, r, term, trunc, info = env.step(STAY)
        assert not term and trunc == (t == limit)
    assert (r, info["reason"], info["lost"]) == (-1.0, "timeout", True)


def test_pickup_on_the_last_step_scores_minus_one_upstream_and_minus_half_before():
    rewards = {}
    for env_id in ("messenger-stage2-upstream", "messenger-stage2"):
        env = ldd_envs.make(env_id, max_steps=3)
        env.reset(seed=2)
        _park(env)
        env.entity("message").pos = (5, 8)
        out = [env.step(RIGHT)[1:4] for _ in range(3)]
        assert out[-1][2] and not out[-1][1]    # truncated by the limit, not terminated
        rewards[env_id] = out[-1][0]
    assert rewards == {"messenger-stage2-upstream": -1.0, "messenger-stage2": -0.5}


def test_without_level_files_the_generator_is_used_and_said():
    env = ldd_envs.make("messenger-stage2-upstream")
    _, info = env.reset(seed=0)
    assert env.levels is None
    assert (info["layout"], info["init_state"], info["variant"]) == ("generated", None, None)
    _, info = ldd_envs.make("messenger-stage1-upstream").reset(seed=0)
    assert info["layout"] == "stage1_cells"
    # the upstream ids add the words-per-sentence field; the old ids' fields stay as recorded
    obs, _ = env.reset(seed=3)
    assert [f.name for f in env.fields] == ["symbols", "manual_sentence_len"]
    assert set(env.step_values(obs)) == {"symbols", "manual_sentence_len"}
    assert obs["manual_sentence_len"].sum() == len(re.findall(r"\w+", obs["manual"].lower()))
    assert [f.name for f in ldd_envs.make("messenger-stage2").fields] == ["symbols"]


@needs_data
def test_stage1_upstream_manual_in_role_order_from_immovable_and_unknown():
    texts = json.loads((DATA / "text_train.json").read_text())
    env = ldd_envs.make("messenger-stage1-upstream", text_path=str(DATA))
    for seed in range(100):
        env.reset(seed=seed)
        for sent, e in zip(env.manual_sentences, env.entities):   # enemy, message, goal: not shuffled
            d = texts[e.name][e.role]
            assert sent in d["immovable"] + d["unknown"]


def test_bad_level_files_name_the_file(tmp_path):
    bad = tmp_path / "init_state_0.txt"
    bad.write_text("\n".join(["." * 10] * 9 + ["..E.M.G.Z."]))
    with pytest.raises(ValueError, match=r"init_state_0.txt: unsupported character 'Z' at row 9, column 8"):
        read_start_state(bad)
    bad.write_text("\n".join(["." * 10] * 9))
    with pytest.raises(ValueError, match="init_state_0.txt: a start state is 10 rows"):
        read_start_state(bad)
    var = tmp_path / "dom_0.txt"
    var.write_text("enemy > Chaser speed=0.5\nmessage > Bomber\ngoal > Immovable\n")
    with pytest.raises(ValueError, match="dom_0.txt: message has movement class 'Bomber'"):
        read_variant(var)
    with pytest.raises(ValueError, match="no level files"):
        MessengerEnv(stage=2, levels_path=str(tmp_path))
    with pytest.raises(ValueError, match="timeout_mode"):
        MessengerEnv(stage=2, timeout_mode="sometimes")


@needs_data
def test_expert_still_wins_upstream_stage2_test():
    env = ldd_envs.make("messenger-stage2-upstream", split="test", text_path=str(DATA))
    assert win_rate(env, ldd_envs.make_policy("expert", env, seed=0), 200) >= 0.95
