"""A toy game whose action is always identifiable from two frames: a token on a 7 x 7 floor moves one
cell (up, down, left, right) or stays; a move is only taken where it stays on the floor, so no
two actions give the same pair of frames. Episodes are recorded with their actions logged
(``action_source = logged``, none on the last step), as ``ingest rollouts --with-actions`` writes."""
from __future__ import annotations

import numpy as np

from ldd_data import Episode, FieldSpec, TrajectoryWriter

H = W = 7
FLOOR, AGENT = 1, 2
MOVES = ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1))   # stay, up, down, left, right
N_ACTIONS = len(MOVES)
FIELDS = [FieldSpec("grid", "uint8", (H, W), "grid", "1 floor, 2 agent")]


def episode(rng: np.random.Generator, length: int, logged: bool = True) -> Episode:
    y, x = int(rng.integers(H)), int(rng.integers(W))
    grids, actions = np.full((length, H, W), FLOOR, np.uint8), []
    for t in range(length):
        grids[t, y, x] = AGENT
        if t == length - 1:
            break
        ok = [a for a, (dy, dx) in enumerate(MOVES) if 0 <= y + dy < H and 0 <= x + dx < W]
        a = int(rng.choice(ok))
        actions.append(a)
        y, x = y + MOVES[a][0], x + MOVES[a][1]
    steps = {"grid": grids}
    if logged:
        steps["action"] = actions + [None]
        steps["action_source"] = ["logged"] * (length - 1) + ["none"]
    return Episode(steps=steps, source="moves", task="move the token")


def make(path, episodes: int, length: int = 12, seed: int = 0, logged: bool = True,
         shard_bytes: int = 64 << 20, splits=("train",)) -> tuple[str, list[list[int]]]:
    """A dataset of ``episodes`` episodes (split ``splits[i % len(splits)]``) and their true actions."""
    rng = np.random.default_rng(seed)
    truth = []
    with TrajectoryWriter(path, fields=FIELDS, name="moves", shard_bytes=shard_bytes) as w:
        for i in range(episodes):
            logged_ep = episode(rng, length, logged=True)
            truth.append(list(logged_ep.steps["action"][:-1]))
            ep = logged_ep if logged else Episode(steps={"grid": logged_ep.steps["grid"]}, source="moves",
                                                   task=logged_ep.task)
            ep.split = splits[i % len(splits)]
            w.add_episode(ep)
    return str(path), truth
