"""Scripted oracle for Messenger: reads the environment's full state (roles, movement types).

Target: the message while the agent does not hold it, the goal once it does. Each step the
expert scores the five actions:

* the cell an action leads to is *unsafe* when an entity that would end the episode badly (the
  enemy; the goal while the agent has no message; in stage 1 also the message when already
  held) is on it or can reach it by its next move (its cell plus, when it moves, its neighbours);
  moving onto the goal with the message (a win) is always safe;
* among safe actions it takes the one with the shortest BFS path to the target, the BFS avoiding
  the unsafe cells and, where possible, a one-cell margin around the enemy; ties go to the cell
  farther from the enemy, then with more safe neighbours (room to escape), then at random.
* with no safe action it takes the one farthest from the enemy.
"""
from __future__ import annotations

from collections import deque

import numpy as np

from ..base import Policy
from .env import MessengerEnv, _dist, _in_grid
from .vocab import DELTAS


def _neighbours(p):
    for dy, dx in DELTAS[1:]:
        q = (p[0] + dy, p[1] + dx)
        if _in_grid(q):
            yield q


def _bfs(start, goal, blocked) -> int | None:
    if start == goal:
        return 0
    seen = {start}
    frontier = deque([(start, 0)])
    while frontier:
        p, d = frontier.popleft()
        for q in _neighbours(p):
            if q == goal:
                return d + 1
            if q not in seen and q not in blocked:
                seen.add(q)
                frontier.append((q, d + 1))
    return None


class MessengerExpert(Policy):
    name = "expert"

    def __init__(self, seed: int | None = None):
        self.rng = np.random.default_rng(seed)

    def reset(self, env, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def act(self, obs, env: MessengerEnv) -> int:
        agent, has_msg = env.agent, env.has_message
        alive = [e for e in env.entities if e.alive]
        target = next(e for e in alive if e.role == ("goal" if has_msg else "message"))
        bad = [e for e in alive if e.role == "enemy" or (e.role == "goal" and not has_msg)
               or (e.role == "message" and has_msg)]
        moving = env.stage == 2
        unsafe: set = set()
        for e in bad:
            unsafe.add(e.pos)
            if moving and e.movement != "immovable":
                unsafe.update(_neighbours(e.pos))
        enemy = next(e for e in alive if e.role == "enemy")
        margin = set(unsafe)
        if moving and enemy.movement != "immovable":
            for p in list(unsafe):
                if _dist(p, enemy.pos) == 1:
                    margin.update(_neighbours(p))
        win_now = target.pos if target.role == "goal" else None

        scored = []
        for a, (dy, dx) in enumerate(DELTAS):
            if not obs["action_mask"][a]:
                continue
            c = (agent[0] + dy, agent[1] + dx)
            if c == win_now or (c == target.pos and not moving):
                return a
            if c in unsafe and c != win_now:
                scored.append((1, 0, -_dist(c, enemy.pos), 0, self.rng.random(), a))
                continue
            d = _bfs(c, target.pos, margin - {target.pos})
            if d is None:
                d = _bfs(c, target.pos, unsafe - {target.pos})
            d = 10 ** 3 if d is None else d
            room = sum(q not in unsafe for q in _neighbours(c))
            scored.append((0, d, -_dist(c, enemy.pos), -room, self.rng.random(), a))
        return min(scored)[-1]
