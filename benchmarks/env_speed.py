"""Environment steps per second on one core (random policy), and our NetHack wrapper against raw NLE.

    python benchmarks/env_speed.py [--steps 20000]

Each environment is stepped by its random policy (resetting at episode ends) for --steps steps; the
RTFM ids (today's rtfm-s1/s2, the new rtfm-simple-v0, each with and without the cell_words observation
where it differs from the default) in 3 interleaved rounds, median, with the ratios simple/s1 and
s1+words/s1; the Messenger ids likewise (today's messenger-stage1/2 against the -upstream ids, stage 2
with the original level files and crowd text from ../shared/data/messenger when present), ratios
upstream/today's; symtouchdown-v0 on the real street graph with synthetic segmentation maps;
NetHack is also stepped raw (``gymnasium.make("NetHackChallenge-v0")``, the same observation keys,
random actions) in interleaved rounds with our wrapper stepped the same way (its language is read
lazily: an agent of the screen alone never pays for it), with every field read at every step, and
driven by our random policy like the rows above; the ratios wrapper/raw are printed
(``--nethack-only``: these rows alone). Last line: one JSON object.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def bench_env(env_id: str, steps: int, **kwargs) -> float:
    import ldd_envs
    env = ldd_envs.make(env_id, **kwargs)
    pol = ldd_envs.make_policy("random", env, seed=0)
    obs, _ = env.reset(seed=0)
    pol.reset(env, seed=0)
    t = time.perf_counter()
    for i in range(steps):
        obs, r, term, trunc, info = env.step(pol.act(obs, env))
        if term or trunc:
            obs, _ = env.reset(seed=i)
    dt = time.perf_counter() - t
    if hasattr(env, "close"):
        env.close()
    return steps / dt


# RTFM: the new ids (and the cell_words observation) against today's, in interleaved rounds (median)
RTFM_ROWS = (("rtfm-s1-v0", {}), ("rtfm-s1-v0+words", {"words": True}), ("rtfm-simple-v0", {}),
             ("rtfm-simple-v0-nowords", {"words": False}), ("rtfm-s2-v0", {}))


def bench_rtfm(steps: int, rounds: int = 3) -> dict[str, float]:
    runs: dict[str, list[float]] = {name: [] for name, _ in RTFM_ROWS}
    for name, kw in RTFM_ROWS:
        bench_env(name.split("+")[0].removesuffix("-nowords"), min(500, steps), **kw)  # warm up
    for _ in range(rounds):
        for name, kw in RTFM_ROWS:
            runs[name].append(bench_env(name.split("+")[0].removesuffix("-nowords"), steps, **kw))
    res = {name: float(np.median(v)) for name, v in runs.items()}
    res["ratio_rtfm_simple_vs_s1"] = res["rtfm-simple-v0"] / res["rtfm-s1-v0"]
    res["ratio_rtfm_s1_words_vs_s1"] = res["rtfm-s1-v0+words"] / res["rtfm-s1-v0"]
    return res


# Messenger: (row, env id, arguments); "+files" rows read ../shared/data/messenger (crowd text, level files)
MESSENGER_DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "messenger"
MESSENGER_ROWS = (("messenger-stage1", "messenger-stage1", {}),
                  ("messenger-stage1-upstream", "messenger-stage1-upstream", {}),
                  ("messenger-stage2", "messenger-stage2", {}),
                  ("messenger-stage2+files", "messenger-stage2", {"text_path": str(MESSENGER_DATA)}),
                  ("messenger-stage2-upstream+files", "messenger-stage2-upstream",
                   {"text_path": str(MESSENGER_DATA)}))


def bench_messenger(steps: int, rounds: int = 3) -> dict[str, float]:
    rows = [r for r in MESSENGER_ROWS if "+files" not in r[0] or (MESSENGER_DATA / "vgdl").is_dir()]
    if len(rows) < len(MESSENGER_ROWS):
        print(f"(no level files at {MESSENGER_DATA}: the +files rows are left out)")
    runs: dict[str, list[float]] = {name: [] for name, _, _ in rows}
    for _, env_id, kw in rows:
        bench_env(env_id, min(500, steps), **kw)  # warm up
    for _ in range(rounds):
        for name, env_id, kw in rows:
            runs[name].append(bench_env(env_id, steps, **kw))
    res = {name: float(np.median(v)) for name, v in runs.items()}
    res["ratio_messenger_s1_upstream_vs_s1"] = res["messenger-stage1-upstream"] / res["messenger-stage1"]
    if "messenger-stage2-upstream+files" in res:
        res["ratio_messenger_s2_upstream_vs_s2"] = (res["messenger-stage2-upstream+files"]
                                                     / res["messenger-stage2+files"])
    return res


def bench_raw_nle(steps: int) -> float:
    import gymnasium as gym
    import nle  # noqa: F401
    env = gym.make("NetHackChallenge-v0", character="mon-hum-neu-mal",
                   observation_keys=("tty_chars", "tty_colors", "tty_cursor"))
    rng = np.random.default_rng(0)
    env.reset()
    n = env.action_space.n
    t = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(int(rng.integers(n)))
        if term or trunc:
            env.reset()
    dt = time.perf_counter() - t
    env.close()
    return steps / dt


TOUCHDOWN_GRAPH = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "touchdown"


def bench_nethack_wrapper(steps: int, read_all: bool = False) -> float:
    """Our wrapper stepped exactly as bench_raw_nle steps NLE (the same random action choice), so
    the difference is the wrapper's; ``read_all``: every field of every observation is read."""
    import ldd_envs
    from ldd_envs.nethack import Observation
    env = ldd_envs.make("nethack")
    rng = np.random.default_rng(0)
    obs, _ = env.reset()
    n = env.action_space.n
    t = time.perf_counter()
    for _ in range(steps):
        if read_all:
            for k in Observation.KEYS:
                obs[k]
        obs, _, term, trunc, _ = env.step(int(rng.integers(n)))
        if term or trunc:
            obs, _ = env.reset()
    dt = time.perf_counter() - t
    env.close()
    return steps / dt


def bench_nethack(steps: int, rounds: int = 3) -> dict[str, float]:
    """Raw NLE against our wrapper: stepped as raw NLE is (its language read lazily, so here
    never), with every field read at every step, and driven by our random policy as the other
    environments are; interleaved rounds, median of each."""
    runs: dict[str, list[float]] = {"nethack": [], "nethack_same_actions": [], "nethack_all_fields_read": [],
                                    "nle_raw": []}
    bench_env("nethack", 500)  # warm up (imports, compiled kernels)
    bench_raw_nle(500)
    for _ in range(rounds):
        runs["nle_raw"].append(bench_raw_nle(steps))
        runs["nethack_same_actions"].append(bench_nethack_wrapper(steps))
        runs["nethack_all_fields_read"].append(bench_nethack_wrapper(steps, read_all=True))
        runs["nethack"].append(bench_env("nethack", steps))
    res = {k: float(np.median(v)) for k, v in runs.items()}
    res["ratio_nethack_wrapper_vs_raw"] = res["nethack_same_actions"] / res["nle_raw"]
    res["ratio_nethack_all_fields_vs_raw"] = res["nethack_all_fields_read"] / res["nle_raw"]
    res["ratio_nethack_random_policy_vs_raw"] = res["nethack"] / res["nle_raw"]
    return res


def bench_symtouchdown(steps: int) -> float | None:
    """symtouchdown-v0 on the real street graph with synthetic maps (random class ids, one per panorama
    within 8 links of 20 random-walk routes; the real maps are not shipped): None without the graph."""
    import tempfile

    from ldd_envs.touchdown import load_graph
    if not (TOUCHDOWN_GRAPH / "nodes.txt").exists():
        return None
    g = load_graph(TOUCHDOWN_GRAPH)
    rng = np.random.default_rng(0)
    routes, near = [], set()
    while len(routes) < 20:
        path = [g.panoids[int(rng.integers(len(g)))]]
        while len(path) < 6 and (nxt := [q for q in g.neighbours(path[-1]) if q not in path]):
            path.append(nxt[int(rng.integers(len(nxt)))])
        if len(path) == 6:
            routes.append({"route_id": len(routes), "navigation_text": "go on", "route_panoids": path})
            frontier = set(path)
            for _ in range(8):
                frontier = {q for p in frontier for q in g.neighbours(p)} - near
                near |= frontier
            near |= set(path)
    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "train.json").write_text("".join(json.dumps(r) + "\n" for r in routes))
        np.savez(Path(d) / "maps.npz", **{p: rng.integers(0, 19, (47, 128)).astype(np.uint8) for p in near})
        kw = {"routes": d, "graph": str(TOUCHDOWN_GRAPH), "segmentation": str(Path(d) / "maps.npz"),
              "max_steps": 8}
        bench_env("symtouchdown-v0", min(500, steps), **kw)
        return bench_env("symtouchdown-v0", steps, **kw)


def report_nethack(steps: int) -> dict[str, float]:
    nh = bench_nethack(steps)
    for name in ("nle_raw", "nethack_same_actions", "nethack_all_fields_read", "nethack"):
        print(f"{name:<24}{nh[name]:>12,.0f} steps/s")
    print(f"NetHack wrapper / raw NLE: {nh['ratio_nethack_wrapper_vs_raw']:.2f} (every field read: "
          f"{nh['ratio_nethack_all_fields_vs_raw']:.2f}; with our random policy's own cost: "
          f"{nh['ratio_nethack_random_policy_vs_raw']:.2f})", flush=True)
    return nh


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--nethack-only", action="store_true", help="only the NetHack rows")
    args = ap.parse_args()
    import ldd_envs
    res = {}
    if args.nethack_only:
        res.update(report_nethack(args.steps))
        print(json.dumps({k: round(v, 4) for k, v in res.items()}))
        return
    rtfm = bench_rtfm(args.steps)
    for name, v in rtfm.items():
        print(f"{name:<24}{v:>12,.0f} steps/s" if not name.startswith("ratio") else f"{name:<24}{v:>12.2f}",
              flush=True)
    res.update(rtfm)
    messenger = bench_messenger(args.steps)
    for name, v in messenger.items():
        print(f"{name:<32}{v:>12,.0f} steps/s" if not name.startswith("ratio") else f"{name:<32}{v:>12.2f}",
              flush=True)
    res.update(messenger)
    for env_id in ldd_envs.env_ids():
        if env_id.startswith(("rtfm-", "messenger-", "symtouchdown", "nethack")):
            continue  # measured above, or below with its own data
        bench_env(env_id, min(500, args.steps))  # warm up (imports, compiled kernels)
        res[env_id] = bench_env(env_id, args.steps)
        print(f"{env_id:<24}{res[env_id]:>12,.0f} steps/s", flush=True)
    td = bench_symtouchdown(args.steps)
    if td is not None:
        res["symtouchdown-v0"] = td
        print(f"{'symtouchdown-v0':<24}{td:>12,.0f} steps/s (synthetic maps)", flush=True)
    res.update(report_nethack(args.steps))
    print(json.dumps({k: round(v, 4) for k, v in res.items()}))


if __name__ == "__main__":
    main()
