"""Two exits: a tiny language-conditioned environment for testing learners (``two-exits-v0``).

A 3 x ``width`` room: walls above and below, a door at each end of the middle row, the agent in the
middle between them (``width=5`` shown; the default, 3, puts the doors next to the agent)::

    # # # # #
    R . @ . B        (R, B: doors of two different colours)
    # # # # #

The episode's ``task`` text names the safe door's colour ("the red door is safe"). Walking into the
safe door wins (+1), into the other loses (-1); both end the episode (terminated), ``width // 2``
steps from the start (1 by default, so a learner test spends its frames on reading). Every other step
gives 0; after ``max_steps`` (8) actions the episode is *truncated* (a time limit, not a terminal
state: ``truncated=True``, reason ``"timeout"``, neither won nor lost).

The two colours, their sides and which of them is safe are drawn independently and uniformly, so
the grid says nothing about which door is safe: a policy that does not read the text wins at most
half its episodes. A policy that does wins every one in ``width // 2`` steps.

Splits: ``train`` draws the task from ``TRAIN_TEMPLATES``; ``dev`` and ``test`` from
``TEST_TEMPLATES``, phrasings never used in training built from the same words (so a vocabulary of
the training text covers them): no held-out task string is ever seen in training. Dev and test
differ only by the seed (the split is mixed into it), like RTFM's.

Observation: ``symbols`` uint8 ``[3, width]`` (0 floor, 1 wall, 2 agent, 3 + colour index for a door of
that colour, ``N_IDS = 7``), ``task`` str, ``action_mask`` bool ``[5]``. Actions as RTFM's: 0 stay,
1 up, 2 down, 3 left, 4 right; up and down are walls (masked; taken anyway they act as stay).
"""
from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from .base import LddEnv, Policy

COLOURS = ("red", "blue", "green", "yellow")
TRAIN_TEMPLATES = ("the {} door is safe", "go through the {} door", "take the {} exit",
                   "the {} exit leads out", "only the {} door is safe")
TEST_TEMPLATES = ("the {} exit is safe", "go through the {} exit", "take the {} door",
                  "only the {} exit leads out")
H, W = 3, 3          # W: the default width
FLOOR, WALL, AGENT, DOOR_BASE = 0, 1, 2, 3
N_IDS = DOOR_BASE + len(COLOURS)
N_ACTIONS = 5
ACTION_NAMES = ("stay", "up", "down", "left", "right")
ROW = 1
SPLITS = ("train", "dev", "test")
_SPLIT_INDEX = {s: i for i, s in enumerate(SPLITS)}
MASK = np.array([True, False, False, True, True])


def texts(split: str) -> list[str]:
    """Every task text of a split."""
    templates = TRAIN_TEMPLATES if split == "train" else TEST_TEMPLATES
    return [t.format(c) for t in templates for c in COLOURS]


class TwoExitsEnv(LddEnv):
    fields: ClassVar[list] = []  # set below (needs ldd_data)

    def __init__(self, split: str = "train", max_steps: int = 8, width: int = W,
                 render_mode: str | None = None):
        if split not in _SPLIT_INDEX:
            raise ValueError(f"split must be one of {SPLITS}, not {split!r}")
        if max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, not {max_steps!r}")
        if width < 3 or width % 2 == 0:
            raise ValueError(f"width must be odd and >= 3 (door, floor..., door), not {width!r}")
        self.split, self.max_steps, self.render_mode = split, int(max_steps), render_mode
        self.width = int(width)
        if self.width != W:
            self.fields = _fields(self.width)
        self._templates = TRAIN_TEMPLATES if split == "train" else TEST_TEMPLATES
        self.action_space = gym.spaces.Discrete(N_ACTIONS)
        self.observation_space = gym.spaces.Dict({
            "symbols": gym.spaces.Box(0, N_IDS - 1, (H, self.width), np.uint8),
            "task": gym.spaces.Text(40, min_length=0, charset="abcdefghijklmnopqrstuvwxyz "),
            "action_mask": gym.spaces.Box(0, 1, (N_ACTIONS,), bool),
        })
        self._done = True

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        episode_seed = int(self.np_random.integers(2 ** 62))
        rng = np.random.default_rng([episode_seed, _SPLIT_INDEX[self.split]])
        left, right = (int(c) for c in rng.choice(len(COLOURS), 2, replace=False))
        self.doors = {0: left, self.width - 1: right}         # column -> colour
        self.safe_col = 0 if rng.random() < 0.5 else self.width - 1
        self.safe_colour = COLOURS[self.doors[self.safe_col]]
        self.task = self._templates[int(rng.integers(len(self._templates)))].format(self.safe_colour)
        self.col, self.t = self.width // 2, 0
        self.won = self.lost = False
        self.reason = None
        self._done = False
        return self._obs(), self._info()

    def step(self, action):
        action = self._count_step(action)
        move = {3: -1, 4: 1}.get(action, 0)
        self.col += move
        reward, terminated = 0.0, False
        if self.col in self.doors:
            terminated = self._done = True
            self.won = self.col == self.safe_col
            self.lost = not self.won
            self.reason = "won" if self.won else "wrong_door"
            reward = 1.0 if self.won else -1.0
        truncated = not terminated and self.t >= self.max_steps
        if truncated:
            self._done, self.reason = True, "timeout"
        return self._obs(), reward, terminated, truncated, self._info()

    def _obs(self) -> dict[str, Any]:
        g = np.full((H, self.width), WALL, np.uint8)
        g[ROW] = FLOOR
        for c, colour in self.doors.items():
            g[ROW, c] = DOOR_BASE + colour
        if not self.won and not self.lost:   # the agent goes through the door it walked into
            g[ROW, self.col] = AGENT
        return {"symbols": g, "task": self.task, "action_mask": MASK.copy()}

    def _info(self) -> dict[str, Any]:
        return {"won": self.won, "lost": self.lost, "reason": self.reason, "steps": self.t}

    def episode_values(self) -> dict[str, Any]:
        return {"task": self.task}

    def render(self) -> str:
        chars = {FLOOR: ".", WALL: "#", AGENT: "@",
                 **{DOOR_BASE + i: c[0].upper() for i, c in enumerate(COLOURS)}}
        rows = [" ".join(chars[int(v)] for v in row) for row in self._obs()["symbols"]]
        return "\n".join([f"step {self.t}/{self.max_steps}  task: {self.task}"] + rows)


class ExitsExpert(Policy):
    """Walks to the safe door (it reads the environment's state, as the other experts do)."""

    name = "expert"

    def __init__(self, seed: int | None = None):
        pass

    def act(self, obs: dict[str, Any], env: TwoExitsEnv) -> int:
        return 3 if env.safe_col < env.col else 4


def _fields(width: int) -> list:
    from ldd_data.format.schema import FieldSpec
    return [FieldSpec("symbols", "uint8", (H, width), "grid",
                      "0 floor, 1 wall, 2 agent, 3 + colour for a door (ldd_envs.exits.COLOURS)")]


TwoExitsEnv.fields = _fields(W)
