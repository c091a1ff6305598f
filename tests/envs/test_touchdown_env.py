"""SymTouchdown (symtouchdown-v0) on the real street graph with synthetic segmentation maps in the real
format: an ingested human route replayed through the environment gives the dataset's observations; the
shortest-path expert wins every route; the rewards, the stop tolerance, the time limit and SILG's
end-on-arrival as documented; a clear message without the maps; and a few steps of pretraining on
recorded episodes and of RL."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import ldd_data
import ldd_envs
from ldd_data.sources.touchdown import ingest_touchdown
from ldd_envs.rollouts import ingest_rollouts
from ldd_envs.touchdown import FORWARD, LEFT, RIGHT, STOP, SymTouchdownEnv, load_graph

GRAPH = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "touchdown"
TEXT = "Go straight past the café, turn right at the lights and stop by the red awning."


def walk(graph, rng, n):
    """A self-avoiding walk of n linked panoramas whose every panorama has at least two links (so a
    route can be turned along)."""
    while True:
        path = [graph.panoids[int(rng.integers(len(graph)))]]
        while len(path) < n:
            nxt = [q for q in graph.neighbours(path[-1]) if q not in path]
            if not nxt:
                break
            path.append(nxt[int(rng.integers(len(nxt)))])
        if len(path) == n:
            return path


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    if not (GRAPH / "nodes.txt").exists():
        pytest.skip(f"the Touchdown graph is not at {GRAPH} (nodes.txt, links.txt)")
    graph = load_graph(GRAPH)
    root = tmp_path_factory.mktemp("symtd")
    rng = np.random.default_rng(5)
    routes = []
    for i, n in enumerate((6, 4, 5)):
        pans = walk(graph, rng, n)
        routes.append({"route_id": f"r{i}", "navigation_text": TEXT, "route_panoids": pans,
                       "start_heading": graph.heading(pans[0], pans[1]), "end_heading": 90.0,
                       "main_pano": pans[-1]})
    for split in ("train", "dev", "test"):
        (root / f"{split}.json").write_text("".join(json.dumps(r) + "\n" for r in routes))
    # a map for every panorama within two links of a route: random classes, so each view is distinct
    near = set()
    for r in routes:
        for p in r["route_panoids"]:
            near.add(p)
            for q in graph.neighbours(p):
                near.add(q)
                near.update(graph.neighbours(q))
    maps = {p: rng.integers(0, 19, (47, 128)).astype(np.uint8) for p in sorted(near)}
    np.savez_compressed(root / "maj_ds_a10.npz", **maps)
    args = {"routes": str(root), "graph": str(GRAPH), "segmentation": str(root / "maj_ds_a10.npz")}
    return graph, routes, root, args


def test_ingested_route_replays_with_the_same_observations(world, tmp_path):
    graph, routes, root, args = world
    out = tmp_path / "ds"
    ingest_touchdown([root / "train.json"], GRAPH, out, segmentation=root / "maj_ds_a10.npz", progress=False)
    ds = ldd_data.open(out)
    env = ldd_envs.make("symtouchdown-v0", **args)
    names = {g.name for g in env.fields}
    assert [f.name for f in env.fields] == [f.name for f in ds.fields if f.name in names]
    for e, r in zip(ds.episode_ids(), routes):
        ep = ds.episode(e)
        obs, _ = env.reset(options={"route": routes.index(r)})
        pans = r["route_panoids"]
        for t in range(len(pans)):
            assert obs["panoid"] == ep["panoid"][t] == pans[t]
            if t == len(pans) - 1:
                break
            turns = 0
            while not math.isclose(float(obs["heading"]), float(ep["heading"][t]), abs_tol=1e-3):
                obs, *_ = env.step(RIGHT)
                turns += 1
                assert turns <= 8, "the route's heading is not one of the panorama's links"
            for name in ("heading", "yaw", "lat", "lng", "caption"):
                assert obs[name] == pytest.approx(ep[name][t]) if name != "caption" else \
                    obs[name] == ep[name][t]
            np.testing.assert_array_equal(obs["segmentation"], ep["segmentation"][t])
            assert obs["action_mask"][FORWARD]
            obs, *_ = env.step(FORWARD)
        obs, reward, term, trunc, info = env.step(STOP)
        assert (reward, term, trunc, info["won"], info["distance_hops"]) == (1.0, True, False, True, 0.0)
        assert info["distance_m"] == 0.0 and info["reason"] == "won"


def test_expert_wins_and_rewards_follow_the_distance(world):
    graph, routes, _, args = world
    env = ldd_envs.make("symtouchdown-v0", split="test", **args)
    expert = ldd_envs.make_policy("expert", env)
    for i in range(len(routes)):
        obs, info = env.reset(options={"route": i})
        total, steps = 0.0, 0
        while True:
            before = graph.distance(env.panoid, env.goal)
            a = expert.act(obs, env)
            obs, reward, term, trunc, info = env.step(a)
            steps += 1
            if term or trunc:
                break
            # a forward along the shortest path is worth a tenth, a turn nothing; both pay the time penalty
            gained = before - graph.distance(env.panoid, env.goal)
            assert reward == pytest.approx(gained / 10 - 0.02)
            assert gained == (1 if a == FORWARD else 0)
            total += reward
        assert info["won"] and reward == 1.0 and not trunc
        assert env.panoid == env.goal and steps <= env.max_steps


def test_stop_elsewhere_tolerance_timeout_and_arrival(world):
    graph, routes, _, args = world
    r = routes[0]
    env = SymTouchdownEnv(**args, success_hops=0)
    env.reset(options={"route": 0})
    _, reward, term, _, info = env.step(STOP)   # at the start, len - 1 links from the goal
    assert (reward, term, info["won"], info["lost"], info["reason"]) == (-1.0, True, False, True,
                                                                          "stopped_elsewhere")
    assert info["distance_hops"] == graph.distance(r["route_panoids"][0], r["main_pano"]) > 0
    assert info["distance_m"] > 0
    # one link short of the goal counts with Touchdown's tolerance of one
    tol = SymTouchdownEnv(**args, success_hops=1)
    tol.reset(options={"route": 0})
    tol.panoid = r["route_panoids"][-2]
    assert tol.step(STOP)[4]["won"]
    # the time limit truncates, with SILG's -1
    short = SymTouchdownEnv(**args, max_steps=3)
    short.reset(options={"route": 0})
    results = [short.step(LEFT) for _ in range(3)]
    assert [x[3] for x in results] == [False, False, True] and results[-1][1] == -1.0
    assert results[-1][4]["reason"] == "timeout" and not results[-1][2]
    with pytest.raises(RuntimeError, match="finished episode"):
        short.step(LEFT)
    # SILG's ending: reaching the goal wins without a stop
    arrive = SymTouchdownEnv(**args, end_on_arrival=True)
    obs, _ = arrive.reset(options={"route": 1})
    expert = ldd_envs.make_policy("expert", arrive)
    actions = []
    while True:
        a = expert.act(obs, arrive)
        actions.append(a)
        obs, reward, term, trunc, info = arrive.step(a)
        if term or trunc:
            break
    assert info["won"] and reward == 1.0 and STOP not in actions


def test_seeded_resets_and_masks(world):
    _, routes, _, args = world
    env = ldd_envs.make("symtouchdown-v0", **args)
    a = [env.reset(seed=s)[1]["route_id"] for s in range(20)]
    b = [env.reset(seed=s)[1]["route_id"] for s in range(20)]
    assert a == b and set(a) == {r["route_id"] for r in routes}
    obs, _ = env.reset(seed=0)
    assert obs["action_mask"].dtype == bool and obs["action_mask"][STOP]
    assert obs["segmentation"].shape == (47, 47) and obs["instruction"] == TEXT


def test_missing_maps_say_what_and_where(world, monkeypatch):
    _, _, root, args = world
    monkeypatch.delenv("TOUCHDOWN_SEGMENTATION", raising=False)
    with pytest.raises(ValueError, match=r"segmentation maps .*TOUCHDOWN_SEGMENTATION.*docs/touchdown.md"):
        SymTouchdownEnv(routes=str(root), graph=str(GRAPH))
    with pytest.raises(ValueError, match="does not exist"):
        SymTouchdownEnv(routes=str(root), graph=str(GRAPH), segmentation=str(root / "nope.npz"))


def test_recorded_episodes_pretrain_and_rl_run(world, tmp_path):
    from ldd_train.config import PretrainConfig
    from ldd_train.loops.pretrain import pretrain
    from ldd_train.rl.config import RLConfig
    from ldd_train.rl.learners import train
    _, _, _, args = world
    out = tmp_path / "rollouts"
    ingest_rollouts("symtouchdown-v0", out, 6, policy="expert", seed=0, env_kwargs=args, progress=False)
    ds = ldd_data.open(out)
    assert ds.num_episodes == 6 and "segmentation" in {f.name for f in ds.fields}
    res = pretrain(PretrainConfig(dataset=str(out), out=str(tmp_path / "pre"), steps=3, batch_size=2,
                                  seq_len=3, eval_every=0, progress=False,
                                  model_args={"layers": 1, "hidden": 16}))
    assert (tmp_path / "pre" / "teacher.pt").exists() and res is not None
    # two steps at most: the synthetic maps cover the panoramas within two links of the routes
    result = train(RLConfig(env="symtouchdown-v0", env_args={**args, "max_steps": 2}, frames=32, actors=0,
                            envs_per_actor=2, unroll=4, eval_episodes=2, eval_envs=2, progress=False,
                            export=False, out=str(tmp_path / "rl"),
                            model_args={"layers": 1, "hidden": 16, "recurrent": False}))
    assert result["frames"] >= 32
