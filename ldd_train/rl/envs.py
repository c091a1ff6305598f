"""A vector of ldd environments stepped together, with automatic reset and per-episode bookkeeping.

Our own small vector (not ``gymnasium.vector``) because the learners need three things from it:
seeds that name every episode (so a run, and each held-out evaluation, is reproducible), the real
final observation of an episode cut by its time limit (its value is bootstrapped, not taken as
zero), and episode results (return, length, won) for the metrics.
"""
from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import ldd_envs


def episode_seed(*key: int) -> int:
    """A reset seed named by integers (run seed, stream, segment, env index, episode number)."""
    return int(np.random.SeedSequence([int(k) & 0xFFFFFFFF for k in key]).generate_state(1)[0])


def make_env(env_id: str, split: str | None, env_args: dict | None = None):
    """``ldd_envs.make`` with ``split=`` when the environment takes one. An unknown id raises
    ``KeyError`` listing the known ones."""
    cls, _ = ldd_envs.env_class(env_id)
    kw = dict(env_args or {})
    if split and "split" in inspect.signature(cls).parameters:
        kw.setdefault("split", split)
    return ldd_envs.make(env_id, **kw)


@dataclass
class Episode:
    ret: float
    length: int
    won: bool
    truncated: bool


@dataclass
class StepResult:
    obs: list                       # next observations (the reset one where an episode ended)
    reward: np.ndarray              # [N] float32
    terminated: np.ndarray          # [N] bool
    truncated: np.ndarray           # [N] bool: the time limit, not a terminal state
    final_obs: dict = field(default_factory=dict)   # env index -> last observation of a truncated episode
    finished: list = field(default_factory=list)    # Episode results of the episodes that ended


class EnvVector:
    """``n`` environments. ``reset(segment)`` starts all of them on episodes seeded by
    ``(seed, stream, segment, env index, k)``, k counting episodes since that reset."""

    def __init__(self, env_id: str, n: int, split: str | None, env_args: dict | None = None, seed: int = 0,
                 stream: int = 0):
        self.envs = [make_env(env_id, split, env_args) for _ in range(n)]
        self.n, self.seed, self.stream = n, seed, stream
        self.segment = 0
        self._k = np.zeros(n, np.int64)
        self._ret = np.zeros(n, np.float64)
        self._len = np.zeros(n, np.int64)
        self.obs: list[dict[str, Any]] = []

    @property
    def action_space(self):
        return self.envs[0].action_space

    def _reset_one(self, i: int) -> dict[str, Any]:
        obs, _ = self.envs[i].reset(seed=episode_seed(self.seed, self.stream, self.segment, i, self._k[i]))
        self._k[i] += 1
        self._ret[i], self._len[i] = 0.0, 0
        return obs

    def reset(self, segment: int = 0) -> list[dict[str, Any]]:
        self.segment = segment
        self._k[:] = 0
        self.obs = [self._reset_one(i) for i in range(self.n)]
        return self.obs

    def step(self, actions) -> StepResult:
        actions = np.asarray(actions).reshape(-1)
        res = StepResult([None] * self.n, np.zeros(self.n, np.float32), np.zeros(self.n, bool),
                         np.zeros(self.n, bool))
        for i, env in enumerate(self.envs):
            obs, r, term, trunc, info = env.step(int(actions[i]))
            res.reward[i], res.terminated[i], res.truncated[i] = r, term, trunc and not term
            self._ret[i] += r
            self._len[i] += 1
            if term or trunc:
                res.finished.append(Episode(float(self._ret[i]), int(self._len[i]), bool(info.get("won")),
                                            bool(trunc and not term)))
                if trunc and not term:
                    res.final_obs[i] = obs
                obs = self._reset_one(i)
            res.obs[i] = obs
        self.obs = res.obs
        return res

    def close(self) -> None:
        for e in self.envs:
            if hasattr(e, "close"):
                e.close()
