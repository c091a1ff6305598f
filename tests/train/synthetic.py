"""A tiny grid world with deterministic dynamics that depend on the language: a token moves one
cell per step (wrapping) in the direction the episode's task names. Every transition is
predictable from the current grid plus the task, so a model can reach 100% cell accuracy, while
copying the last frame gets exactly (cells - 2) / cells."""
from __future__ import annotations

import numpy as np

from ldd_data import Episode, FieldSpec, TrajectoryWriter

H = W = 6
FLOOR, AGENT, ROCK = 1, 2, 3
MOVES = {"right": (0, 1), "left": (0, -1), "down": (1, 0), "up": (-1, 0)}
FIELDS = [FieldSpec("grid", "uint8", (H, W), "grid", "0 unused, 1 floor, 2 agent, 3 rock"),
          FieldSpec("note", "string", (), "text", "a step text that says nothing useful")]


def episode(direction: str, start: tuple[int, int], length: int, rock: tuple[int, int]) -> Episode:
    dy, dx = MOVES[direction]
    grids = np.full((length, H, W), FLOOR, np.uint8)
    y, x = start
    for t in range(length):
        grids[t][rock] = ROCK
        grids[t, y, x] = AGENT
        y, x = (y + dy) % H, (x + dx) % W
    return Episode(steps={"grid": grids, "note": [f"step {t % 3}" for t in range(length)]},
                   source="synthetic", task=f"go {direction}")


def make(path, episodes: int, length: int, seed: int = 0, split: str = "train") -> str:
    rng = np.random.default_rng(seed)
    names = list(MOVES)
    with TrajectoryWriter(path, fields=FIELDS, name="synthetic") as w:
        for i in range(episodes):
            ep = episode(names[i % 4], (int(rng.integers(H)), int(rng.integers(W))), length,
                         (int(rng.integers(H)), int(rng.integers(W))))
            ep.split = split
            w.add_episode(ep)
    return str(path)
