"""Recording our own NetHack games as NLE does (ttyrec3 + xlogfile), for demos, tests and benchmarks.

NLE writes an xlogfile row only when NetHack itself ends a game (death, quit, ascension). A game
our loop stops at ``max_steps`` would otherwise be missing from the xlogfile, and a converter
matching rows to files would lose or mismatch it, so the recorder appends a row for it, built from
the last observation, with ``death=stopped by recorder`` and ``ldd_stopped=1``.
"""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from .policy import CHARACTER, ENV_ID, POLICIES, WALK_KEYS, choose_action
from .xlogfile import write_line

# nle's blstats indices (nle/nethack/nethack.py: BLSTATS)
_SCORE, _HP, _HPMAX, _DEPTH, _TIME, _DNUM, _DLEVEL = 9, 10, 11, 12, 20, 23, 24


def record(out: str | Path, episodes: int, policy: str = "walk", seed: int = 0, max_steps: int = 1000,
           progress: bool = True) -> list[dict[str, Any]]:
    """Play ``episodes`` games into ``out``; returns one summary per game (file, steps, how it ended)."""
    import gymnasium as gym
    import nle  # noqa: F401
    from tqdm import tqdm

    if policy not in POLICIES:
        raise ValueError(f"policy {policy!r}: available for NetHack: {', '.join(POLICIES)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    env = gym.make(ENV_ID, character=CHARACTER, save_ttyrec_every=1, savedir=str(out),
                   observation_keys=("tty_chars", "blstats"), max_episode_steps=max_steps + 1)
    rng = np.random.default_rng(seed)
    summaries = []
    stopped_rows = []
    try:
        bar = tqdm(range(episodes), desc=f"record nethack:{policy}", unit="game", disable=not progress)
        for _ in bar:
            obs, _ = env.reset()
            ttyrec = Path(env.unwrapped.nethack._ttyrec)
            keys = [int(a) for a in env.unwrapped.actions]
            index_of = {k: i for i, k in enumerate(keys)}
            walk = [index_of[k] for k in WALK_KEYS if k in index_of]
            start = int(time.time())
            ended, steps = False, 0
            while not ended and steps < max_steps:
                a = choose_action(policy, rng, obs["tty_chars"], keys, index_of, walk)
                obs, _, term, _, _ = env.step(a)
                steps += 1
                ended = bool(term)
            summaries.append({"ttyrec": ttyrec.name, "steps": steps, "ended": ended})
            if not ended:
                b = np.asarray(obs["blstats"])
                stopped_rows.append({
                    "version": "3.6.6", "points": int(b[_SCORE]), "deathdnum": int(b[_DNUM]),
                    "deathlev": int(b[_DLEVEL]), "maxlvl": int(b[_DEPTH]), "hp": int(b[_HP]),
                    "maxhp": int(b[_HPMAX]), "deaths": 0, "role": "Mon", "race": "Hum", "gender": "Mal",
                    "align": "Neu", "name": "Agent", "death": "stopped by recorder", "turns": int(b[_TIME]),
                    "realtime": int(time.time()) - start, "starttime": start, "endtime": int(time.time()),
                    # ttyrecname last: nle.dataset reads it as the rest of the line
                    "ldd_stopped": 1, "ttyrecname": ttyrec.name})
            bar.set_postfix(steps=steps)
    finally:
        env.close()
    xlog = out / f"nle.{os.getpid()}.xlogfile"
    with open(xlog, "a") as f:
        f.writelines(write_line(row) for row in stopped_rows)
    return summaries
