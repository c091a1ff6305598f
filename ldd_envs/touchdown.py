"""SymTouchdown: following a Touchdown instruction through the real Manhattan street graph
(``symtouchdown-v0``), with segmentation views as the observation, as SILG's symbolic Touchdown.

The agent stands at a panorama facing one of its outgoing links. Actions:

- 0 ``forward``: along the link it faces, to the linked panorama; it then faces that panorama's
  outgoing link nearest to the heading it arrived with (it keeps going straight where it can);
- 1 ``left`` / 2 ``right``: turn on the spot to the next outgoing link counter-clockwise / clockwise;
- 3 ``stop``: end the episode. It is won when the agent stops within ``success_hops`` links of the
  goal (``0``, the default: at the goal panorama; Touchdown's task-completion metric counts one
  link away too, ``success_hops=1``).

SILG's environment has no stop action: its agent picks one of the panorama's link directions (turn
and forward in one action) and wins when it reaches the goal, with no tolerance.
``end_on_arrival=True`` gives that ending here (reaching the goal wins; ``stop`` stays available).
Rewards follow SILG: each step that does not end the episode earns ``(d_before - d_after) / 10``
(``d`` the shortest-path distance to the goal in links) plus ``time_penalty`` (-0.02); winning
earns +1; stopping anywhere else, or running out of ``max_steps`` (64), gives -1 (the time limit
truncates the episode: ``truncated=True``, reason ``timeout``).

Observation: the fields of a Touchdown dataset (``ldd_data.sources.touchdown``, the same code makes
both, so a recorded step and an ingested route step are equal): ``panoid``, ``heading``, ``yaw``,
``lat``, ``lng``, the ``[47, 47]`` ``segmentation`` view facing the heading and its ``caption``; the
episode's ``instruction``; ``action_mask`` (``forward`` where a link is faced, turns where the
panorama has more than one link, ``stop`` always). ``info``: ``won``, ``lost``, ``reason``,
``steps``, and at the end ``distance_hops`` / ``distance_m`` from where the agent stopped to the goal.

Data: the graph (``nodes.txt``, ``links.txt``: ``../shared/data/touchdown``, CC BY 4.0), the route
files (the official JSON lines, ``train.json`` / ``dev.json`` / ``test.json``) and the segmentation
maps (``maj_ds_a10.npz``-shaped: one ``[rows, >= 47]`` class-id map per panoid). The maps are not
shipped (they come from the Street View panoramas, see docs/touchdown.md); without them the
environment says what is missing and where to get it. Paths are arguments, or the environment
variables ``TOUCHDOWN_GRAPH``, ``TOUCHDOWN_ROUTES`` (a file, or a folder holding ``<split>.json``) and
``TOUCHDOWN_SEGMENTATION``.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from ldd_data.sources.touchdown import (SegmentationMaps, TouchdownGraph, caption, touchdown_fields,
                                        view_window)

from .base import LddEnv, Policy

FORWARD, LEFT, RIGHT, STOP = range(4)
ACTION_NAMES = ("forward", "left", "right", "stop")
SPLITS = ("train", "dev", "test")
WHERE = "docs/touchdown.md"
VIEW_CACHE = 20_000   # views kept per environment (~45 MB at most)
_GRAPHS: dict[str, TouchdownGraph] = {}   # resolved graph folder -> graph: every env of a process shares it


def _path(value, variable: str, what: str) -> Path:
    value = value or os.environ.get(variable)
    if not value:
        raise ValueError(f"symtouchdown needs {what}: pass it as an argument or set {variable} (see {WHERE})")
    p = Path(value).expanduser()
    if not p.exists():
        raise ValueError(f"symtouchdown: {what} {p} does not exist (see {WHERE})")
    return p


def load_graph(graph_dir: str | os.PathLike) -> TouchdownGraph:
    key = str(Path(graph_dir).resolve())
    if key not in _GRAPHS:
        _GRAPHS[key] = TouchdownGraph.load(key)
    return _GRAPHS[key]


def read_routes(path: Path, graph: TouchdownGraph) -> list[dict[str, Any]]:
    """The routes of an official JSON-lines file whose panoramas are all in the graph."""
    routes = []
    with open(path, encoding="utf-8") as f:
        for no, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                r = json.loads(line)
                pans, text = r["route_panoids"], r["navigation_text"]
            except (ValueError, KeyError, TypeError) as e:
                raise ValueError(f"{path}:{no}: not a Touchdown route ({e})") from None
            if not pans or not isinstance(text, str) or any(p not in graph for p in pans):
                raise ValueError(f"{path}:{no}: route {r.get('route_id')!r} has no panoramas, no text, or "
                                 f"panoramas missing from the graph")
            routes.append(r)
    if not routes:
        raise ValueError(f"{path}: no routes")
    return routes


class SymTouchdownEnv(LddEnv):
    env_id = "symtouchdown-v0"
    fields: ClassVar[list] = []   # per instance: the maps' row count is part of the segmentation shape

    def __init__(self, split: str = "train", routes: str | None = None, graph: str | None = None,
                 segmentation: str | None = None, max_steps: int = 64, success_hops: int = 0,
                 time_penalty: float = -0.02, end_on_arrival: bool = False, render_mode: str | None = None):
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, not {split!r}")
        if max_steps < 1 or success_hops < 0:
            raise ValueError(f"max_steps must be >= 1 and success_hops >= 0 (got {max_steps}, "
                             f"{success_hops})")
        self.split, self.max_steps, self.success_hops = split, int(max_steps), int(success_hops)
        self.time_penalty, self.end_on_arrival = float(time_penalty), bool(end_on_arrival)
        self.render_mode = render_mode
        self.graph = load_graph(_path(graph, "TOUCHDOWN_GRAPH",
                                      "the street graph folder (nodes.txt, links.txt)"))
        rpath = _path(routes, "TOUCHDOWN_ROUTES", "the route files (train.json, dev.json, test.json)")
        if rpath.is_dir():
            rpath = rpath / f"{split}.json"
        self.routes = read_routes(rpath, self.graph)
        self.maps = SegmentationMaps(_path(
            segmentation, "TOUCHDOWN_SEGMENTATION",
            "the segmentation maps (maj_ds_a10.npz of SILG's SymTouchdown, one class-id map per panorama; "
            "they are computed from the Street View panoramas, which the Touchdown authors hand out on "
            "request)"))
        self.fields = touchdown_fields(self.maps.shape[0])
        self.action_space = gym.spaces.Discrete(len(ACTION_NAMES))
        rows = self.maps.shape[0]
        self.observation_space = gym.spaces.Dict({
            "segmentation": gym.spaces.Box(0, 255, (rows, 47), np.uint8),
            "action_mask": gym.spaces.Box(0, 1, (len(ACTION_NAMES),), bool),
        })
        self._views: dict[tuple[str, float], tuple[np.ndarray, str]] = {}
        self._done = True

    # ------------------------------------------------------------------ graph moves
    def _links(self, panoid: str) -> list[float]:
        return sorted(set(self.graph.neighbours(panoid).values()))

    def _ahead(self) -> str | None:
        """The panorama the faced link leads to (None where no link is faced)."""
        for q, h in self.graph.neighbours(self.panoid).items():
            if h == self.heading:
                return q
        return None

    def _nearest_link(self, panoid: str, heading: float) -> float:
        links = self._links(panoid)
        if not links:
            return heading
        return min(links, key=lambda h: (180 - abs(abs(h - heading) - 180), h))

    def _turn(self, clockwise: bool) -> None:
        links = [h for h in self._links(self.panoid) if h != self.heading]
        if links:
            gap = (lambda h: (h - self.heading) % 360) if clockwise else (lambda h: (self.heading - h) % 360)
            self.heading = min(links, key=lambda h: (gap(h), h))

    def _distance(self, metric: str = "hops") -> float:
        return self.graph.distance(self.panoid, self.goal, metric)

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """``options``: ``route`` (index into this split's routes) instead of a seeded draw."""
        super().reset(seed=seed)
        options = options or {}
        i = options.get("route")
        self.route_index = int(self.np_random.integers(len(self.routes))) if i is None else int(i)
        self.route = r = self.routes[self.route_index]
        self.instruction = r["navigation_text"]
        self.panoid, self.goal = r["route_panoids"][0], r.get("main_pano") or r["route_panoids"][-1]
        start = r.get("start_heading")
        self.heading = self._nearest_link(self.panoid, float(start) if start is not None else 0.0)
        self.t, self.won, self.lost, self.reason, self._done = 0, False, False, None, False
        self._d = self._distance()
        return self._obs(), self._info()

    def step(self, action):
        action = self._count_step(action)
        if action == FORWARD:
            nxt = self._ahead()
            if nxt is not None:
                self.panoid = nxt
                self.heading = self._nearest_link(nxt, self.heading)
        elif action in (LEFT, RIGHT):
            self._turn(clockwise=action == RIGHT)
        d = self._distance()
        arrived = self.end_on_arrival and d <= self.success_hops
        terminated = action == STOP or arrived
        truncated = not terminated and self.t >= self.max_steps
        if terminated:
            self.won = d <= self.success_hops
            self.lost = not self.won
            self.reason = "won" if self.won else "stopped_elsewhere"
            reward = 1.0 if self.won else -1.0
        elif truncated:
            self.reason, reward = "timeout", -1.0
        else:
            reward = (self._d - d) / 10 + self.time_penalty
        self._d = d
        self._done = terminated or truncated
        return self._obs(), float(reward), terminated, truncated, self._info()

    def _view(self, yaw: float) -> tuple[np.ndarray, str]:
        """The view facing the heading and its caption, kept per (panorama, heading): reading a map
        out of the .npz and captioning it cost ~2 ms, and agents turn back and forth."""
        key = (self.panoid, self.heading)
        hit = self._views.get(key)
        if hit is None:
            view = view_window(self.maps.get(self.panoid), self.heading, yaw)
            view.flags.writeable = False
            hit = self._views[key] = (view, caption(view))
            if len(self._views) > VIEW_CACHE:
                self._views.pop(next(iter(self._views)))
        return hit

    def _obs(self) -> dict[str, Any]:
        i = self.graph.index[self.panoid]
        yaw = float(self.graph.yaw[i])
        view, text = self._view(yaw)
        mask = np.ones(len(ACTION_NAMES), bool)
        mask[FORWARD] = self._ahead() is not None
        mask[LEFT] = mask[RIGHT] = len(self._links(self.panoid)) > 1
        return {"panoid": self.panoid, "heading": np.float32(self.heading), "yaw": np.float32(yaw),
                "lat": float(self.graph.lat[i]), "lng": float(self.graph.lng[i]), "segmentation": view.copy(),
                "caption": text, "instruction": self.instruction, "action_mask": mask}

    def _info(self) -> dict[str, Any]:
        info = {"won": self.won, "lost": self.lost, "reason": self.reason, "steps": self.t,
                "route_id": self.route.get("route_id")}
        if self._done:
            info["distance_hops"] = self._d
            info["distance_m"] = self._distance("metres")
        return info

    def episode_values(self) -> dict[str, Any]:
        return {"instruction": self.instruction}

    def render(self) -> str:
        o = self._obs()
        d = self._distance()
        return (f"step {self.t}/{self.max_steps} at {self.panoid} facing {self.heading:.0f} deg, "
                f"{d:.0f} links from the goal\n{o['caption']}\ninstruction: {self.instruction}")

    def close(self) -> None:
        self.maps.close()


class ShortestPathExpert(Policy):
    """Walks a shortest path to the goal (it reads the environment's state, as the other experts do):
    turn towards the next panorama of the path, the shorter way round; forward; stop at the goal."""

    name = "expert"

    def __init__(self, seed: int | None = None):
        pass

    def act(self, obs: dict[str, Any], env: SymTouchdownEnv) -> int:
        if env.panoid == env.goal:
            return STOP
        path = env.graph.shortest_path(env.panoid, env.goal)
        if len(path) < 2:
            return STOP   # the goal cannot be reached from here
        want = env.graph.heading(path[0], path[1])
        if math.isclose(want, env.heading):
            return FORWARD
        return RIGHT if (want - env.heading) % 360 <= 180 else LEFT
