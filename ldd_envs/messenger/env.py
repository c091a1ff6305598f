"""Messenger stages 1 and 2 (Hanjie et al. 2021), written from the published rules.

Grid 10x10 without walls; moves off the grid are no-ops (and masked in ``action_mask``).
Actions: 0 stay, 1 up, 2 down, 3 left, 4 right. Three entities play the roles enemy, message and
goal; which entity plays which role comes from the split's games (see ``games.py``).

Stage 1 (as the original ``StageOne``): the agent starts at the centre (5, 5); the three
entities take three of the four cells at distance 2, (3,5) (5,3) (5,7) (7,5), and never move.
The agent starts *with* the message with probability ``message_prob`` (0.2). The episode ends at
the first contact with an entity: +1 and won for the right one (the message when the agent does
not hold it, the goal when it does), -1 and lost for any other (enemy, goal without the
message, message while already holding it). Step limit 4 (the original training script).

Stage 2 (as the original ``StageTwo``): the agent starts without the message; agent and entities
start on distinct uniformly random cells, each entity at Manhattan distance >= ``min_start_dist``
(3) from the agent (the original's hand-made init-state files are not available). Each role gets a
movement type drawn uniformly from ``movement_types``: chaser (steps to a neighbouring cell that
minimises the Manhattan distance to the agent), fleeing (maximises it; may stay put when every
move brings it closer, e.g. in a corner), immovable. A moving entity moves with probability
``speed`` (0.5) each step; ties are broken at random; an entity never enters another entity's
cell (so one entity channel suffices) nor leaves the grid. Touching the message picks it up
(+0.5, the message disappears), touching the goal with it delivers (+1, won), touching the
enemy (-1, lost) or the goal without the message (-1, lost) ends the episode. Step limit 64 (the
original stage-2 training script).

A step: the agent moves and contacts are resolved; if the episode goes on, the entities move and
contacts are resolved again (an entity moving onto the agent touches it just the same).
Reaching the step limit truncates the episode, ``lost`` with reason ``timeout``; ``timeout_mode``
"add" (these ids' default) adds ``timeout_reward`` (-1) to the last step's reward, "replace" (the
original training script: a last step that does not win scores -1) puts it in its place.

Options the upstream ids (``upstream.py``) set, off by default so the ids above behave as they did:
``levels_path`` (stage 2: start states and movement variants from the original level files, see
``levels.py``; without it the generator above places the entities and draws the movements),
``train_sampling="half"`` (split ``train``: each reset draws from the single-combination games with
probability 1/2, else from the multi-combination games, as the original ``TwoEnvWrapper``; "uniform":
one game uniformly from their union) and ``manual_rule="upstream"`` (stage 1: the sentences in the
order enemy, message, goal, each drawn from the entity's ``immovable`` and ``unknown`` sentences
together, as the original ``StageOne``). ``info["layout"]`` says where the start state came from
(``levels``, ``generated``, or ``stage1_cells`` for stage 1), with ``init_state`` and ``variant``
naming the files, and ``game_pool`` which games the role assignment was drawn from.
"""
from __future__ import annotations

import re
import string
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from ..base import LddEnv
from .games import TEXT_FILE, load_games
from .levels import load_levels
from .text import CrowdText, GeneratedText, make_manual, stage1_manual
from .vocab import (ACTION_NAMES, DELTAS, ENTITY_ID, MOVEMENTS, NO_MESSAGE_ID, RENDER_CHAR, ROLES,
                    WITH_MESSAGE_ID)

try:  # ldd_data is optional for the environment itself
    from ldd_data.format.schema import FieldSpec
except Exception:  # pragma: no cover
    FieldSpec = None

H = W = 10
STAGE1_CELLS = ((3, 5), (5, 3), (5, 7), (7, 5))
STAGE1_START = (5, 5)

SYMBOLS_DESCRIPTION = ("Messenger grid [y, x, channel], uint8 ids: channel 0 entities (2 airplane, 3 mage, "
                       "4 dog, 5 bird, 6 fish, 7 scientist, 8 thief, 9 ship, 10 ball, 11 robot, 12 queen, "
                       "13 sword; 0 empty), channel 1 the agent without the message (15), channel 2 the "
                       "agent with the message (16)")
FIELDS = [FieldSpec("symbols", "uint8", (H, W, 3), "grid", SYMBOLS_DESCRIPTION)] if FieldSpec else []
# words per manual sentence, counted as ldd_train's tokenizer counts them (lower-cased \w+ runs), so a
# model can cut the tokenised manual back into its sentences (the EMMA encoder does)
SENTENCE_LEN_DESCRIPTION = ("Messenger manual: number of words (lower-cased \\w+ runs, the tokenizer's rule) "
                            "of each of the 3 sentences, in the manual's order")
SENTENCE_LEN = (FieldSpec("manual_sentence_len", "uint8", (3,), "scalar", SENTENCE_LEN_DESCRIPTION)
                if FieldSpec else None)
_WORD = re.compile(r"\w+")


@dataclass
class Entity:
    name: str
    role: str
    movement: str
    pos: tuple[int, int]
    alive: bool = True
    speed: float = 0.5                   # probability of moving on a step (moving types only)

    @property
    def id(self) -> int:
        return ENTITY_ID[self.name]


def _dist(a, b) -> int:
    return abs(a[0] - b[0]) + abs(a[1] - b[1])


def _in_grid(p) -> bool:
    return 0 <= p[0] < H and 0 <= p[1] < W


class MessengerEnv(LddEnv):
    """Messenger stage 1 or 2.

    Arguments: ``stage`` (1 or 2), ``split`` (train, train_mc, train_sc, val, test),
    ``games_path`` (the original games.json; default: the package's fallback split, or
    ``<text_path>/games.json`` when ``text_path`` is a folder holding one), ``text_path`` (a
    folder with the original text_*.json, or one such file; default: the built-in generator),
    ``max_steps`` (4 / 64), ``message_prob`` (stage 1), ``speed``, ``movement_types`` (stage 2),
    ``min_start_dist`` (stage 2), ``no_movement_p``, ``timeout_reward``, ``timeout_mode`` ("add",
    "replace"), ``levels_path`` (stage 2: a folder with ``stage_2/`` and ``stage_2_nd/``),
    ``train_sampling`` ("uniform", "half"), ``manual_rule`` ("ours", "upstream"; stage 1),
    ``sentence_lengths`` (adds the field ``manual_sentence_len [3]``: words per manual sentence),
    ``movement_rule`` ("ours": the best free neighbouring cell, a fleeing entity with no better cell
    stays; "vgdl": py-vgdl's rule, see ``_vgdl_move``).
    """

    fields = FIELDS
    metadata = {"render_modes": ["ansi"]}

    def __init__(self, stage: int = 2, split: str = "train", games_path: str | None = None,
                 text_path: str | None = None, max_steps: int | None = None, message_prob: float = 0.2,
                 speed: float = 0.5, movement_types: tuple[str, ...] = MOVEMENTS, min_start_dist: int = 3,
                 no_movement_p: float = 0.15, timeout_reward: float = -1.0, render_mode: str | None = "ansi",
                 timeout_mode: str = "add", levels_path: str | None = None, train_sampling: str = "uniform",
                 manual_rule: str = "ours", sentence_lengths: bool = False, movement_rule: str = "ours"):
        if stage not in (1, 2):
            raise ValueError(f"stage {stage}: only stages 1 and 2 are implemented")
        if not set(movement_types) <= set(MOVEMENTS) or not movement_types:
            raise ValueError(f"movement_types {movement_types!r}: subset of {MOVEMENTS}")
        self.stage, self.split = stage, split
        self.max_steps = max_steps if max_steps is not None else (4 if stage == 1 else 64)
        self.message_prob, self.speed = message_prob, speed
        self.movement_types = tuple(movement_types)
        self.min_start_dist, self.timeout_reward = min_start_dist, timeout_reward
        self.render_mode = render_mode
        for name, value, allowed in (("timeout_mode", timeout_mode, ("add", "replace")),
                                     ("train_sampling", train_sampling, ("uniform", "half")),
                                     ("manual_rule", manual_rule, ("ours", "upstream")),
                                     ("movement_rule", movement_rule, ("ours", "vgdl"))):
            if value not in allowed:
                raise ValueError(f"{name} {value!r}: use one of {allowed}")
        if levels_path is not None and stage != 2:
            raise ValueError("levels_path: the level files are stage-2 levels; stage 1 has fixed positions")
        self.timeout_mode, self.train_sampling, self.manual_rule = timeout_mode, train_sampling, manual_rule
        self.sentence_lengths, self.movement_rule = sentence_lengths, movement_rule
        if sentence_lengths and SENTENCE_LEN is not None:
            self.fields = [*FIELDS, SENTENCE_LEN]
        if text_path is not None:
            tp = Path(text_path)
            if tp.is_dir():
                if games_path is None and (tp / "games.json").exists():
                    games_path = tp / "games.json"
                tp = tp / TEXT_FILE[split]
            self.text = CrowdText(tp, no_movement_p)
        else:
            self.text = GeneratedText(no_movement_p)
        self.games_path = games_path
        self.games = load_games(split, games_path)
        # split "train" sampled half and half: (pool name, games) of each half
        self.pools = ((("train_single_comb", load_games("train_sc", games_path)),
                       ("train_multi_comb", load_games("train_mc", games_path)))
                      if split == "train" and train_sampling == "half" else None)
        self.levels_path = levels_path
        self.levels = load_levels(levels_path, split) if levels_path is not None else None
        self.start_state = self.variant = None
        self.pool: str | None = None
        self.action_space = spaces.Discrete(len(ACTION_NAMES))
        self.observation_space = spaces.Dict({
            "symbols": spaces.Box(0, 255, (H, W, 3), np.uint8),
            "manual": spaces.Text(max_length=4096, min_length=0, charset=string.printable + "’€™"),
            "action_mask": spaces.MultiBinary(len(ACTION_NAMES)),
        })
        if sentence_lengths:
            self.observation_space.spaces["manual_sentence_len"] = spaces.Box(0, 255, (3,), np.uint8)
        self.entities: list[Entity] = []
        self.agent = STAGE1_START
        self.has_message = False
        self.manual_sentences: list[str] = []
        self.t = 0
        self.done = True
        self.game: tuple[str, str, str] | None = None

    # ------------------------------------------------------------------ state access
    def entity(self, role: str) -> Entity:
        return next(e for e in self.entities if e.role == role)

    def entity_at(self, pos) -> Entity | None:
        for e in self.entities:
            if e.alive and e.pos == pos:
                return e
        return None

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        if self.pools is not None:
            self.pool, games = self.pools[0] if rng.random() < 0.5 else self.pools[1]
        else:
            self.pool, games = self.split, self.games
        self.game = tuple(games[rng.integers(len(games))])
        speeds = (self.speed,) * 3
        if self.stage == 1:
            movements = ("immovable",) * 3
            cells = [STAGE1_CELLS[i] for i in rng.permutation(4)[:3]]
            self.agent = STAGE1_START
            self.has_message = bool(rng.random() < self.message_prob)
        elif self.levels is not None:
            self.start_state = self.levels.start_states[rng.integers(len(self.levels.start_states))]
            self.variant = self.levels.variants[rng.integers(len(self.levels.variants))]
            movements, speeds = self.variant.movements, self.variant.speeds
            self.agent, cells = self.start_state.agent, list(self.start_state.positions)
            self.has_message = self.start_state.has_message
        else:
            movements = tuple(self.movement_types[i] for i in rng.integers(len(self.movement_types), size=3))
            while True:
                flat = rng.choice(H * W, size=4, replace=False)
                pts = [(int(f) // W, int(f) % W) for f in flat]
                if all(_dist(pts[0], p) >= self.min_start_dist for p in pts[1:]):
                    break
            self.agent, cells = pts[0], pts[1:]
            self.has_message = False
        self.entities = [Entity(n, r, m, c, speed=s)
                         for n, r, m, c, s in zip(self.game, ROLES, movements, cells, speeds)]
        if self.stage == 1 and self.manual_rule == "upstream":
            self.manual_sentences = stage1_manual(self.text, rng, self.game)
        else:
            self.manual_sentences = make_manual(self.text, rng, self.game, movements)
        self.manual = " ".join(self.manual_sentences)
        self._sentence_len = np.array([min(255, len(_WORD.findall(x.lower())))
                                       for x in self.manual_sentences], np.uint8)
        self.t, self.done = 0, False
        self.last_info = self._info(None)
        return self._obs(), dict(self.last_info)

    def step(self, action: int):
        if self.done:
            raise RuntimeError("step() after the episode ended; call reset()")
        action = int(action)
        if not 0 <= action < len(DELTAS):
            raise ValueError(f"action {action}: use 0..{len(DELTAS) - 1}")
        self.t += 1
        dy, dx = DELTAS[action]
        new = (self.agent[0] + dy, self.agent[1] + dx)
        if _in_grid(new):
            self.agent = new
        reward, reason = self._contact()
        if reason is None and self.stage == 2:
            self._move_entities()
            r2, reason = self._contact()
            reward += r2
        terminated = reason is not None and reason != "picked_up"
        if reason == "picked_up":
            reason = None
        truncated = False
        if not terminated and self.t >= self.max_steps:
            truncated, reason = True, "timeout"
            reward = self.timeout_reward if self.timeout_mode == "replace" else reward + self.timeout_reward
        self.done = terminated or truncated
        self.last_info = self._info(reason)
        return self._obs(), float(reward), terminated, truncated, dict(self.last_info)

    # ------------------------------------------------------------------ rules
    def _contact(self) -> tuple[float, str | None]:
        """Resolve the agent touching an entity: (reward, reason or None)."""
        e = self.entity_at(self.agent)
        if e is None:
            return 0.0, None
        if e.role == "enemy":
            return -1.0, "enemy"
        if e.role == "goal":
            return (1.0, "delivered") if self.has_message else (-1.0, "goal_without_message")
        # the message
        if self.stage == 1:
            return (-1.0, "message_twice") if self.has_message else (1.0, "message")
        self.has_message, e.alive = True, False
        return 0.5, "picked_up"

    def _move_entities(self) -> None:
        rng = self.np_random
        for e in self.entities:
            if not e.alive or e.movement == "immovable" or rng.random() >= e.speed:
                continue
            e.pos = self.entity_move(e, rng)

    def entity_move(self, e: Entity, rng: np.random.Generator) -> tuple[int, int]:
        """Where a moving entity goes when it moves this step (chaser / fleeing rule)."""
        if self.movement_rule == "vgdl":
            return self._vgdl_move(e, rng)
        options = [e.pos]  # staying is allowed only when it is the best (fleeing into a corner)
        for dy, dx in DELTAS[1:]:
            p = (e.pos[0] + dy, e.pos[1] + dx)
            if _in_grid(p) and not any(o is not e and o.alive and o.pos == p for o in self.entities):
                options.append(p)
        if len(options) == 1:
            return e.pos
        moves = options[1:]
        if e.movement == "chaser":
            best = min(_dist(p, self.agent) for p in moves)
            cands = [p for p in moves if _dist(p, self.agent) == best]
        else:  # fleeing
            best = max(_dist(p, self.agent) for p in options)
            cands = [p for p in moves if _dist(p, self.agent) == best] or [e.pos]
        return cands[rng.integers(len(cands))] if len(cands) > 1 else cands[0]

    def _vgdl_move(self, e: Entity, rng: np.random.Generator) -> tuple[int, int]:
        """py-vgdl's ``Chaser`` / ``Fleeing``: one of the 4 directions that bring it closer to (take it
        farther from) the agent, any of the 4 when none does; a move off the grid is stepped back.
        Entities share no cell here, so a move onto another entity is stepped back too."""
        d0 = _dist(e.pos, self.agent)
        steps = [(e.pos[0] + dy, e.pos[1] + dx) for dy, dx in DELTAS[1:]]
        good = [p for p in steps if (_dist(p, self.agent) < d0 if e.movement == "chaser"
                                     else _dist(p, self.agent) > d0)] or steps
        p = good[rng.integers(len(good))] if len(good) > 1 else good[0]
        if not _in_grid(p) or any(o is not e and o.alive and o.pos == p for o in self.entities):
            return e.pos
        return p

    # ------------------------------------------------------------------ observations
    def action_mask(self) -> np.ndarray:
        y, x = self.agent
        return np.array([True, y > 0, y < H - 1, x > 0, x < W - 1], dtype=bool)

    def _symbols(self) -> np.ndarray:
        g = np.zeros((H, W, 3), dtype=np.uint8)
        for e in self.entities:
            if e.alive:
                g[e.pos[0], e.pos[1], 0] = e.id
        if self.has_message:
            g[self.agent[0], self.agent[1], 2] = WITH_MESSAGE_ID
        else:
            g[self.agent[0], self.agent[1], 1] = NO_MESSAGE_ID
        return g

    def _obs(self) -> dict[str, Any]:
        obs = {"symbols": self._symbols(), "manual": self.manual, "action_mask": self.action_mask()}
        if self.sentence_lengths:
            obs["manual_sentence_len"] = self._sentence_len
        return obs

    def _info(self, reason: str | None) -> dict[str, Any]:
        won = reason in ("delivered", "message") if self.stage == 1 else reason == "delivered"
        lost = reason is not None and not won
        return {"won": bool(won), "lost": bool(lost), "reason": reason, "t": self.t,
                "has_message": self.has_message, "game": dict(zip(ROLES, self.game or ())),
                "movements": {e.role: e.movement for e in self.entities},
                "layout": "stage1_cells" if self.stage == 1 else
                          "levels" if self.start_state is not None else "generated",
                "init_state": self.start_state.name if self.start_state is not None else None,
                "variant": self.variant.name if self.variant is not None else None,
                "game_pool": self.pool}

    def episode_values(self) -> dict[str, Any]:
        return {"manual": self.manual}

    def render(self) -> str:
        rows = [["."] * W for _ in range(H)]
        for e in self.entities:
            if e.alive:
                rows[e.pos[0]][e.pos[1]] = RENDER_CHAR[e.name]
        rows[self.agent[0]][self.agent[1]] = "&" if self.has_message else "@"
        legend = ", ".join(f"{RENDER_CHAR[e.name]}={e.name} "
                           f"({e.role}, {e.movement}{'' if e.alive else ', taken'})"
                           for e in self.entities)
        return "\n".join("".join(r) for r in rows) + \
            f"\n@/&=agent without/with message; {legend}; t={self.t}/{self.max_steps}\n"


class MessengerStage1(MessengerEnv):
    def __init__(self, **kwargs):
        super().__init__(stage=1, **kwargs)


class MessengerStage2(MessengerEnv):
    def __init__(self, **kwargs):
        super().__init__(stage=2, **kwargs)
