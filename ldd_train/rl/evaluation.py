"""Held-out evaluation: a fixed set of seeded episodes on the environment's test split, played
greedily (arg-max of the masked logits) and sampled, scored by win rate (with a 95% Wilson
interval), mean return and mean episode length.

Episode ``i`` of an evaluation is always reset with the seed ``episode_seed(seed, EVAL_STREAM, i)``,
so every evaluation of a run, and of any other run with the same ``--eval-episodes``, plays the
same games. What chooses the actions is a *chooser* (``choose(obs, starts, sample) -> actions``):
the learners pass their agent (:class:`ldd_train.rl.acting.AgentActor`), ``evaluate-policy``
passes exported policies (:class:`PolicyChooser`).
"""
from __future__ import annotations

import math
from typing import Any, Protocol

import numpy as np

from .envs import episode_seed, make_env

EVAL_STREAM = 991           # seed stream of held-out episodes (training uses 0..actors)
EVAL_COLUMNS = ["frames", "episodes", "win_rate", "win_low", "win_high", "mean_return", "mean_length"]


class Chooser(Protocol):
    def choose(self, obs: list[dict[str, Any]], starts: np.ndarray, sample: bool) -> np.ndarray: ...


def wilson(wins: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95% Wilson score interval of a win rate."""
    if n == 0:
        return 0.0, 1.0
    p = wins / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def play(chooser: Chooser, env_id: str, split: str | None, episodes: int, sample: bool, seed: int = 0,
         n_envs: int = 32, env_args: dict | None = None, max_steps: int = 100_000) -> dict[str, float]:
    """Play held-out episodes ``0..episodes-1`` (``n_envs`` at a time) and score them."""
    n = max(1, min(n_envs, episodes))
    envs = [make_env(env_id, split, env_args) for _ in range(n)]
    if hasattr(chooser, "bind"):   # policies that read the game's state (experts) get the slots' games
        chooser.bind(envs)
    nxt = 0
    slot_ep = [-1] * n
    obs: list = [None] * n
    ret, length = np.zeros(n), np.zeros(n, np.int64)
    results: list[tuple[float, int, bool]] = []
    starts = np.zeros(n, bool)

    def start(i: int) -> None:
        nonlocal nxt
        if nxt >= episodes:
            slot_ep[i] = -1
            return
        slot_ep[i] = nxt
        obs[i], _ = envs[i].reset(seed=episode_seed(seed, EVAL_STREAM, nxt))
        ret[i], length[i], starts[i] = 0.0, 0, True
        nxt += 1

    for i in range(n):
        start(i)
    while any(e >= 0 for e in slot_ep):
        live = [i for i in range(n) if slot_ep[i] >= 0]
        # every slot gets an action (finished slots replay their last observation, result ignored),
        # so a recurrent chooser keeps one state row per slot
        acts = chooser.choose([obs[i] if obs[i] is not None else obs[live[0]] for i in range(n)], starts,
                              sample)
        starts[:] = False
        for i in live:
            o, r, term, trunc, info = envs[i].step(int(acts[i]))
            ret[i] += r
            length[i] += 1
            obs[i] = o
            if term or trunc or length[i] >= max_steps:
                results.append((float(ret[i]), int(length[i]), bool(info.get("won"))))
                start(i)
    for e in envs:
        if hasattr(e, "close"):
            e.close()
    wins = sum(w for _, _, w in results)
    lo, hi = wilson(wins, len(results))
    return {"episodes": len(results), "win_rate": wins / max(len(results), 1), "win_low": lo, "win_high": hi,
            "mean_return": float(np.mean([r for r, _, _ in results])) if results else 0.0,
            "mean_length": float(np.mean([n_ for _, n_, _ in results])) if results else 0.0}


def evaluate(chooser: Chooser, env_id: str, split: str | None, episodes: int, seed: int = 0, n_envs: int = 32,
             env_args: dict | None = None, modes: tuple[str, ...] = ("greedy", "sampled")) -> dict[str, dict]:
    """{mode: scores} for greedy and sampled play of the same held-out episodes."""
    return {m: play(chooser, env_id, split, episodes, sample=(m == "sampled"), seed=seed, n_envs=n_envs,
                    env_args=env_args) for m in modes}


class PolicyChooser:
    """Any ``ldd_envs.Policy`` factory (e.g. an exported ``policy.pt2``) as a chooser: one policy per
    slot, reset at each episode start (its recurrent state with it)."""

    def __init__(self, make_policy, env_id: str, split: str | None, env_args: dict | None = None,
                 seed: int = 0):
        self.make_policy, self.seed = make_policy, seed
        self.env = make_env(env_id, split, env_args)  # what Policy.reset/act are handed, until bound
        self.envs: list | None = None
        self.policies: list = []

    def bind(self, envs: list) -> None:
        """The environments of the slots: policy ``i`` is handed ``envs[i]`` (a scripted expert reads
        the state of the game it plays, not of a probe)."""
        self.envs = envs

    def choose(self, obs, starts, sample):
        while len(self.policies) < len(obs):
            self.policies.append(self.make_policy(len(self.policies)))
        out = np.zeros(len(obs), np.int64)
        for i, (o, p) in enumerate(zip(obs, self.policies)):
            env = self.envs[i] if self.envs is not None else self.env
            if starts[i]:
                p.sample = sample
                p.reset(env, seed=episode_seed(self.seed, EVAL_STREAM, 7, i))
            out[i] = p.act(o, env)
        return out
