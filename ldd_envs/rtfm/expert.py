"""Scripted oracle for RTFM: read the manual, find the weapon, fight the right monster.

Per step it parses ``obs['manual']`` and ``obs['task']`` (cached per manual), reads the monsters and
items on the grid by name from the environment's full state, and then:

1. target = the monster whose kind the manual puts in the task's group; its element is the first
   word of its name; good modifiers = those the manual says beat that element.
2. If the equipped item has a good modifier, the goal is the target's cell (moving into it attacks);
   otherwise the goal is the good item's cell.
3. Every free cell gets its cheapest cost to the goal (Dijkstra over the 4x4 room, never through
   a monster that is not the goal): entering a cell costs 1, plus 10 x the chance of being attacked
   there next step (stage 2: each hostile monster next to the cell attacks with ``move_prob``;
   the target is hostile only while unarmed), plus 20 if it holds an item we must not pick up.
   The expert takes the action (staying included, which costs 1 plus its own risk) that minimises
   step cost + remaining cost; in stage 1 this is a plain shortest path.
4. When the goal is unreachable (e.g. the good item lies under a monster) it takes the least risky
   move that keeps farthest from the monsters.
"""
from __future__ import annotations

import heapq
from typing import Any

from ..base import Policy
from .env import (
    _FREE,
    _NEIGHBOURS,
    DELTAS,
    ELEMENTS,
    GROUPS,
    MODIFIERS,
    MONSTERS,
    RtfmEnv,
    W,
)


def parse_manual(manual: str) -> tuple[dict[str, str], dict[str, str]]:
    """``(modifier -> element, monster kind -> group)`` from a manual's sentences."""
    beats, groups = {}, {}
    for sent in manual.split("."):
        sent = sent.strip()
        if not sent:
            continue
        if " beat " in sent:
            names, elem = sent.split(" beat ")
            for n in names.split(", "):
                beats[n] = elem
        elif " are " in sent:
            names, grp = sent.split(" are ")
            for n in names.split(", "):
                groups[n] = grp
    return beats, groups


def _manhattan(p: int, q: int) -> int:
    return abs(p // W - q // W) + abs(p % W - q % W)


class RtfmExpert(Policy):
    name = "expert"

    def __init__(self, seed: int | None = None):
        self.seed = seed  # the expert is deterministic; kept for the constructor contract
        self._manual = None
        self._parsed = ({}, {})

    def reset(self, env, seed: int | None = None) -> None:
        self._manual = None

    def act(self, obs: dict[str, Any], env: RtfmEnv) -> int:
        if obs["manual"] != self._manual:
            self._manual = obs["manual"]
            self._parsed = parse_manual(self._manual)
        beats, groups = self._parsed
        group = obs["task"][len("defeat the "):]
        monsters = [m for m in env.monsters if m.alive]
        target = next(m for m in monsters if groups.get(m.name.split(" ", 1)[1]) == group)
        others = [m for m in monsters if m is not target]
        weakness = target.name.split(" ", 1)[0]
        good = {mod for mod, el in beats.items() if el == weakness}
        inv = obs["inventory"]
        armed = bool(inv) and inv.split(" ", 1)[0] in good
        a = env.agent_pos
        bad_items = {p for p, it in env.items.items() if it.name.split(" ", 1)[0] not in good}
        if armed:
            goal = target.pos
            # the good item would be swapped away if we stepped on another item
            bad_items = set(env.items)
        else:
            goal = next((p for p, it in env.items.items() if it.name.split(" ", 1)[0] in good), None)
        hard = {m.pos for m in others} | ({target.pos} if not armed else set())
        # hazard of ending the step on a cell: a hostile monster next to it attacks with move_prob
        hostile = others if armed else monsters
        pm = env.move_prob if env.stage >= 2 else 0.0
        hazard = {}
        if pm > 0:
            for m in hostile:
                for q in _NEIGHBOURS[m.pos]:
                    hazard[q] = 1.0 - (1.0 - hazard.get(q, 0.0)) * (1.0 - pm)
        dist = _distances(goal, hard, bad_items, hazard) if goal is not None and goal not in hard else None
        if dist is not None and a not in dist:
            dist = None
        best, best_key = 0, None
        for act, d in enumerate(DELTAS):
            q = a + d
            if q not in _FREE or (q in hard and q != goal):
                continue
            if dist is not None:
                if q not in dist:
                    continue
                if act == 0:
                    step_cost = 1.0 + HAZARD_WEIGHT * hazard.get(a, 0.0)
                else:
                    step_cost = _enter_cost(q, goal, bad_items, hazard)
                key = (step_cost + dist[q], act)
            else:  # no reachable goal (e.g. the good item lies under a monster): stay safe and far
                if q != a and q in bad_items:
                    continue
                key = (HAZARD_WEIGHT * hazard.get(q, 0.0) - min(_manhattan(q, m.pos) for m in monsters), act)
            if best_key is None or key < best_key:
                best, best_key = act, key
        return best


HAZARD_WEIGHT = 10.0  # a death risk p costs like 10 * p extra steps
BAD_ITEM_COST = 20.0  # crossing an item that would swap the right weapon away


def _enter_cost(q: int, goal: int, bad_items, hazard) -> float:
    if q == goal:
        return 1.0
    return 1.0 + HAZARD_WEIGHT * hazard.get(q, 0.0) + (BAD_ITEM_COST if q in bad_items else 0.0)


def _distances(goal: int, hard, bad_items, hazard) -> dict[int, float]:
    """Cheapest cost from every free cell to ``goal`` (Dijkstra; the goal itself may be a monster)."""
    dist = {goal: 0.0}
    heap = [(0.0, goal)]
    while heap:
        dq, q = heapq.heappop(heap)
        if dq > dist[q]:
            continue
        if q != goal and q in hard:
            continue
        step = _enter_cost(q, goal, bad_items, hazard)
        for p in _NEIGHBOURS[q]:
            if p in hard:
                continue
            nd = dq + step
            if nd < dist.get(p, 1e18):
                dist[p] = nd
                heapq.heappush(heap, (nd, p))
    return dist


__all__ = ["ELEMENTS", "GROUPS", "MODIFIERS", "MONSTERS", "RtfmExpert", "parse_manual"]
