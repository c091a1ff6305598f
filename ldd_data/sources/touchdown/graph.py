"""The Touchdown street graph: panoramas, their directed links and shortest-path distances.

Why here: the ingester validates routes against it (every step must follow a link) and takes each
step's heading from it; the Touchdown environment's reward needs distances to the goal panorama.
The graph is read from the two text files of the Touchdown repository, by path, never copied:

- ``nodes.txt``: ``panoid,yaw,lat,lng`` (yaw: compass heading, degrees clockwise from north, that
  the centre column of the panorama faces);
- ``links.txt``: ``start_panoid,heading,end_panoid`` (heading: compass direction of the link at
  ``start_panoid``).

Distances are to a target, over directed links, in ``hops`` (links taken) or ``metres`` (sum of
great-circle lengths of the links, haversine on lat/lng with the mean Earth radius). One target's
distances from every node are computed at once (BFS / Dijkstra over the reversed links) and kept in
an LRU cache: the reward asks for the distance from many positions to one goal.
"""
from __future__ import annotations

import hashlib
import heapq
import math
import os
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...jit import njit

EARTH_RADIUS_M = 6_371_008.8  # mean Earth radius (IUGG), metres
METRICS = ("hops", "metres")


class GraphError(ValueError):
    """A graph file that cannot be read, or a question about panoramas the graph does not link."""


@dataclass(frozen=True)
class Node:
    panoid: str
    yaw: float
    lat: float
    lng: float


def haversine_m(lat1: float, lng1: float, lat2: float, lng2: float) -> float:
    """Great-circle distance in metres between two points given in degrees."""
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dp, dl = p2 - p1, math.radians(lng2 - lng1)
    h = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * EARTH_RADIUS_M * math.asin(min(1.0, math.sqrt(h)))


class TouchdownGraph:
    """Panoramas and directed links; ``TouchdownGraph.load(dir)`` reads the official files."""

    def __init__(self, nodes: list[tuple[str, float, float, float]], links: list[tuple[str, float, str]],
                 sha256: str | None = None, path: str | None = None, cache_size: int = 256):
        self.panoids: list[str] = [n[0] for n in nodes]
        self.index: dict[str, int] = {}
        for i, p in enumerate(self.panoids):
            if p in self.index:
                raise GraphError(f"panorama {p} is listed twice in the nodes")
            self.index[p] = i
        self.yaw = np.array([n[1] for n in nodes], dtype=np.float64)
        self.lat = np.array([n[2] for n in nodes], dtype=np.float64)
        self.lng = np.array([n[3] for n in nodes], dtype=np.float64)
        n = len(self.panoids)
        self._out: list[dict[int, float]] = [{} for _ in range(n)]  # node -> {neighbour: heading}
        self._in: list[list[int]] = [[] for _ in range(n)]
        for a, h, b in links:
            ia, ib = self.index.get(a), self.index.get(b)
            if ia is None or ib is None:
                raise GraphError(f"link {a} -> {b} names a panorama missing from the nodes")
            if ib not in self._out[ia]:
                self._in[ib].append(ia)
            self._out[ia][ib] = float(h)
        self.num_links = sum(len(d) for d in self._out)
        self.sha256 = sha256
        self.path = path
        self.cache_size = int(cache_size)
        self._cache: OrderedDict[tuple[int, str], np.ndarray] = OrderedDict()

    # ------------------------------------------------------------------ loading
    @classmethod
    def load(cls, graph_dir: str | os.PathLike, cache_size: int = 256) -> TouchdownGraph:
        """Read ``nodes.txt`` and ``links.txt`` from ``graph_dir`` (about half a second for the real
        graph)."""
        d = Path(graph_dir)
        digests, tables = [], {}
        for name, kinds in (("nodes.txt", (str, float, float, float)), ("links.txt", (str, float, str))):
            p = d / name
            try:
                raw = p.read_bytes()
            except OSError as e:
                raise GraphError(f"{p}: cannot read the Touchdown graph ({e.strerror or e})") from None
            digests.append(hashlib.sha256(raw).hexdigest())
            rows = []
            for no, line in enumerate(raw.decode("utf-8").splitlines(), 1):
                if not line.strip():
                    continue
                parts = line.strip().split(",")
                if len(parts) != len(kinds):
                    raise GraphError(f"{p}:{no}: expected {len(kinds)} comma-separated values, "
                                     f"got {len(parts)}")
                try:
                    rows.append(tuple(k(v) for k, v in zip(kinds, parts)))
                except ValueError:
                    raise GraphError(f"{p}:{no}: not a number in {line.strip()!r}") from None
            tables[name] = rows
        # identity of the graph: both files' contents
        sha = hashlib.sha256(("nodes.txt " + digests[0] + "\nlinks.txt " + digests[1]).encode()).hexdigest()
        return cls(tables["nodes.txt"], tables["links.txt"], sha256=sha, path=str(d), cache_size=cache_size)

    # ------------------------------------------------------------------ structure
    def __len__(self) -> int:
        return len(self.panoids)

    def __contains__(self, panoid: str) -> bool:
        return panoid in self.index

    def __repr__(self) -> str:
        return (f"TouchdownGraph({len(self)} panoramas, {self.num_links} links, "
                f"path={self.path!r})")

    def _i(self, panoid: str) -> int:
        try:
            return self.index[panoid]
        except KeyError:
            raise GraphError(f"unknown panorama {panoid!r}") from None

    def node(self, panoid: str) -> Node:
        i = self._i(panoid)
        return Node(panoid, float(self.yaw[i]), float(self.lat[i]), float(self.lng[i]))

    def neighbours(self, panoid: str) -> dict[str, float]:
        """Panoramas one link away from ``panoid`` -> the link's heading, in heading order."""
        out = self._out[self._i(panoid)]
        return {self.panoids[j]: h for j, h in sorted(out.items(), key=lambda kv: (kv[1], kv[0]))}

    def linked(self, a: str, b: str) -> bool:
        ia, ib = self.index.get(a), self.index.get(b)
        return ia is not None and ib is not None and ib in self._out[ia]

    def heading(self, a: str, b: str) -> float:
        """Compass heading (degrees, clockwise from north) of the link from ``a`` to ``b``."""
        ia, ib = self._i(a), self._i(b)
        try:
            return self._out[ia][ib]
        except KeyError:
            raise GraphError(f"no link from {a} to {b}") from None

    def link_metres(self, a: str, b: str) -> float:
        """Great-circle length of the link ``a -> b`` (the two panoramas need not be linked)."""
        ia, ib = self._i(a), self._i(b)
        return haversine_m(self.lat[ia], self.lng[ia], self.lat[ib], self.lng[ib])

    # ------------------------------------------------------------------ distances
    def distances_to(self, target: str, metric: str = "hops") -> np.ndarray:
        """Shortest-path distance from every panorama (in ``self.panoids`` order) to ``target``;
        ``inf`` where the target cannot be reached. Read-only; cached per (target, metric)."""
        if metric not in METRICS:
            raise ValueError(f"metric {metric!r} not in {METRICS}")
        t = self._i(target)
        key = (t, metric)
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        dist = self._bfs(t) if metric == "hops" else self._dijkstra(t)
        dist.flags.writeable = False
        self._cache[key] = dist
        while len(self._cache) > self.cache_size:
            self._cache.popitem(last=False)
        return dist

    def distance(self, a: str, b: str, metric: str = "hops") -> float:
        """Shortest-path distance from ``a`` to ``b`` along links (``inf`` if unreachable). In metres
        without every distance to ``b`` cached, one A* search (the straight-line distance is a lower
        bound of every path's length): milliseconds where ``distances_to`` takes a second."""
        if metric == "metres" and (self._i(b), metric) not in self._cache:
            return self._astar_m(self._i(a), self._i(b))
        return float(self.distances_to(b, metric)[self._i(a)])

    def shortest_path(self, a: str, b: str, metric: str = "hops") -> list[str]:
        """One shortest path from ``a`` to ``b`` (both included); ``[]`` if unreachable."""
        dist = self.distances_to(b, metric)
        i, t = self._i(a), self._i(b)
        if not math.isfinite(dist[i]):
            return []
        path = [i]
        while i != t:  # step to a neighbour on a shortest path: its distance plus the link's cost
            best = None
            for j in self._out[i]:
                cost = 1.0 if metric == "hops" else self._edge_m(i, j)
                on_path = math.isclose(dist[j] + cost, dist[i], rel_tol=1e-9, abs_tol=1e-6)
                if on_path and (best is None or dist[j] < dist[best]):
                    best = j
            i = best
            path.append(i)
        return [self.panoids[k] for k in path]

    def _edge_m(self, i: int, j: int) -> float:
        return haversine_m(self.lat[i], self.lng[i], self.lat[j], self.lng[j])

    def _in_csr(self) -> tuple[np.ndarray, np.ndarray]:
        """The in-links as CSR arrays (``indptr``, ``indices``), made once."""
        if getattr(self, "_csr", None) is None:
            lens = np.array([len(x) for x in self._in], dtype=np.int64)
            indptr = np.concatenate([[0], np.cumsum(lens)])
            indices = np.array([u for x in self._in for u in x], dtype=np.int64)
            self._csr = (indptr, indices)
        return self._csr

    def _bfs(self, t: int) -> np.ndarray:
        # over CSR arrays, compiled: ~1 ms on the 29,641-panorama graph where a queue of Python
        # lists took ~0.25 s, which an environment paid at every reset to a new goal
        indptr, indices = self._in_csr()
        return _bfs_csr(indptr, indices, t, len(self))

    def _astar_m(self, a: int, b: int) -> float:
        lat, lng = self.lat, self.lng

        def h(u: int) -> float:
            return haversine_m(lat[u], lng[u], lat[b], lng[b])
        best = {a: 0.0}
        heap = [(h(a), 0.0, a)]
        while heap:
            _, g, v = heapq.heappop(heap)
            if v == b:
                return g
            if g > best[v]:
                continue
            for u in self._out[v]:
                ng = g + haversine_m(lat[v], lng[v], lat[u], lng[u])
                if ng < best.get(u, math.inf):
                    best[u] = ng
                    heapq.heappush(heap, (ng + h(u), ng, u))
        return math.inf

    def _dijkstra(self, t: int) -> np.ndarray:
        n = len(self)
        dist = [math.inf] * n
        dist[t] = 0.0
        heap = [(0.0, t)]
        inn, lat, lng = self._in, self.lat.tolist(), self.lng.tolist()
        while heap:
            d, v = heapq.heappop(heap)
            if d > dist[v]:
                continue
            for u in inn[v]:
                nd = d + haversine_m(lat[u], lng[u], lat[v], lng[v])
                if nd < dist[u]:
                    dist[u] = nd
                    heapq.heappush(heap, (nd, u))
        return np.array(dist, dtype=np.float64)


@njit
def _bfs_csr(indptr: np.ndarray, indices: np.ndarray, t: int, n: int) -> np.ndarray:
    """Hops from every node to ``t`` along links (``indices[indptr[v]:indptr[v + 1]]``: the nodes with
    a link into ``v``); ``inf`` where ``t`` cannot be reached."""
    dist = np.full(n, np.inf)
    queue = np.empty(n, np.int64)
    dist[t] = 0.0
    queue[0] = t
    head, tail = 0, 1
    while head < tail:
        v = queue[head]
        head += 1
        for k in range(indptr[v], indptr[v + 1]):
            u = indices[k]
            if dist[u] == np.inf:
                dist[u] = dist[v] + 1.0
                queue[tail] = u
                tail += 1
    return dist
