"""RTFM ("Read to Fight Monsters", Zhong et al. 2020), implemented from the published rules.

The original code is CC BY-NC; nothing here is taken from it. Every rule the publication leaves
open is decided below; the tests in ``tests/envs/test_rtfm.py`` check each one.

World
-----
* The room is a 6x6 grid whose border is wall, so 4x4 = 16 free cells (rows/cols 1..4).
* An episode holds: the agent, a *target* monster, a *distractor* monster, a *good* item and a
  *bad* item, on 5 distinct free cells chosen uniformly (see "Layouts" for the one rejection rule).
* Vocabularies: 9 monster kinds ``MONSTERS`` (wolf, jaguar, panther, goblin, bat, imp, shaman, ghost,
  zombie), 3 groups ``GROUPS`` (star alliance, order of the forest, rebel enclave), 4 elements
  ``ELEMENTS`` (cold, fire, lightning, poison), 8 modifiers ``MODIFIERS`` (grandmasters, blessed,
  shimmering, gleaming, fanatical, mysterious, soldiers, arcane; apostrophes dropped) and 8 item
  kinds ``ITEMS`` (sword, axe, morningstar, polearm, knife, katana, cutlass, spear).
* A monster is shown as ``"<element> <monster>"`` (e.g. ``"fire wolf"``); its element is its
  weakness. An item is shown as ``"<modifier> <item>"`` (e.g. ``"blessed sword"``); only the
  modifier matters, the item kind is decoration drawn uniformly (the two items get different kinds).
* An *assignment* is a pair of maps: monster kind -> group and modifier -> element. Each episode
  draws one assignment from its split's pool (see "Splits"), then: a target group uniformly; a
  distractor group uniformly among the other two; the target's and the distractor's kind uniformly
  among the kinds of those groups; the target's element uniformly among elements that have at least
  one modifier; the distractor's element uniformly among the *other* such elements; the good item's
  modifier uniformly among the modifiers that beat the target's element, the bad item's among those
  that beat the distractor's element. Hence the good item beats only the target and the bad item
  only the distractor.

Language
--------
* ``task``: ``"defeat the <target group>"``.
* ``manual`` (the "wiki"): one sentence per element that has modifiers, ``"<m1>, <m2> beat
  <element>."``, and one per group, ``"<k1>, <k2>, <k3> are <group>."``, covering the *whole*
  assignment (not only the entities on the grid). Sentence order and the order of names inside a
  sentence are shuffled per episode; sentences are joined by a single space.
* ``inventory``: the equipped item's name, or ``""``.

Actions and dynamics (one ``step``)
-----------------------------------
* Actions: 0 stay, 1 up (row-1), 2 down (row+1), 3 left (col-1), 4 right (col+1).
* ``action_mask``: stay is always valid; a move is invalid exactly when its destination is a wall.
  An invalid action, if taken anyway, acts as stay.
* The agent moves first. Moving into a monster's cell is an attack; the agent stays where it is.
  Moving onto an item equips it. The agent holds at most one item: if it already holds one, the
  two are *swapped* (the old item is left on that cell, under the agent), so a wrong pick can be
  undone. An item under the agent is not picked up again until the agent leaves and re-enters.
* Combat happens whenever the agent and a monster would share a cell, whoever moved. Its outcome
  depends only on the equipped item: if the item's modifier beats the monster's element (under the
  episode's assignment) the monster dies, otherwise (wrong item or no item) the agent dies.
  Combat always ends the episode: killing the target wins (+1, reason ``"won"``); killing the
  distractor loses (-1, ``"killed_distractor"``); the agent dying loses (-1, ``"died"``).
  A dead monster or agent is removed from ``symbols`` in the final observation.
* Stage 1: monsters never move. Stage >= 2 ("moving monsters"): after the agent's move, if the
  episode is not over, each monster in turn (target first, then distractor) independently with
  probability ``move_prob`` (default 0.25) steps to a uniformly chosen 4-neighbour that is not a wall,
  not the other monster and strictly reduces its Manhattan distance to the agent; if no neighbour
  does, it stays. Monsters may stand on items (the item stays, in layer 1). Stepping onto the agent
  is combat as above (the monster "attacks").
* Reward: ``-time_penalty`` (default 0.01) on every non-final step; the final step gets exactly +1
  (win) or -1 (loss), without the penalty.
* Time-out: the agent gets ``max_steps`` (default 80) actions; if the 80th does not end the game,
  it is a loss (-1, reason ``"timeout"``). Because the loss is a rule of the game, time-out is
  reported as ``terminated=True`` (``truncated`` is always False).
* ``info``: ``won`` (bool), ``lost`` (bool), ``reason`` (None while running, else ``"won"``,
  ``"died"``, ``"killed_distractor"``, ``"timeout"``), ``steps`` (actions taken).

Layouts
-------
Positions are rejection-sampled until (a) the good item is reachable from the agent without entering
a monster's cell (the bad item may be crossed: the swap rule makes that recoverable) and (b) the
target is reachable from the good item's cell without entering the distractor's or the bad item's
cell (crossing the bad item while armed would swap the weapon away). With five entities on 16 cells
this rejects only corner cases; it guarantees every stage-1 episode is winnable.

Splits
------
Assignments are split at the level of single facts, so *no* fact ("blessed beat fire", "wolf are
star alliance") of an evaluation manual ever appears in a training manual. Deterministically:

* modifiers are ordered by a fixed shuffle (``random.Random(2022)``); the modifier at position i
  gets base b = i % 4; it may beat elements {b, b+1} (mod 4) in train and {b+2, b+3} in eval.
  A split's modifier pool is every map that picks an allowed element per modifier and leaves no
  element without a modifier (train and eval each have the same number of maps, see ``POOLS``).
* monster kinds are ordered by a fixed shuffle (``random.Random(2023)``); the kind at position i
  gets base b = i % 3; it may be in groups {b+1, b+2} (mod 3) in train and in group b in eval.
  The pool is every such map leaving no group empty. (Eval therefore has a single monster map;
  eval variety comes from the modifier maps, the entities drawn, items and layouts.)

``split="train"`` uses the train pools, ``"dev"`` and ``"test"`` the eval pools; dev and test share
the distribution but the split name is mixed into the seed, so ``reset(seed=s)`` differs between
them (and from train).

Seeding
-------
``reset(seed=s)`` reseeds gymnasium's ``np_random``; each reset draws a 62-bit episode seed from it
and plays the episode (layout, language, monster moves) from ``random.Random(4 * episode_seed +
split_index)``. Identical seeds give identical trajectories for identical actions.

Observation
-----------
* ``symbols``: ``uint8 [6, 6, 2]``. Layer 0 is the cell's occupant (empty, wall, agent or monster),
  layer 1 the item lying on the floor (empty or item), so a monster or the agent can stand on an
  item. Ids (``ENTITY_NAMES[id]`` is the cell text; ``ENTITY_WORDS`` gives word ids into ``WORDS``):
  0 empty (``""``), 1 wall (``"wall"``), 2 agent (``"you"``), 3 + 9 * element + kind for monster
  ``"<element> <kind>"`` (3..38), 39 + 8 * modifier + item for item ``"<modifier> <item>"`` (39..102).
  ``N_IDS = 103``.
* ``manual``, ``task``, ``inventory``: str as above. ``action_mask``: bool [5].
* ``cell_words`` (only with ``words=True``): ``uint8 [6, 6, NAME_TOKENS=4]``, the words of each cell's
  text as ids into ``WORDS`` (the occupant's name, then the floor item's, packed left, 0-padded), so a
  model can read the grid as SIR does, with the manual's word embeddings. ``WORDS`` holds every word of
  the cell texts, manual and task; the dataset field's description ends with it (``WORDS_MARK``).

``rtfm-simple-v0`` (:mod:`ldd_envs.rtfm.simple`) is this class with upstream's simplest stage's
vocabulary, split, manual order, item rule, layout, reward and step limit.
"""
from __future__ import annotations

import itertools
import random
import string
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from ..base import LddEnv

MONSTERS = ("wolf", "jaguar", "panther", "goblin", "bat", "imp", "shaman", "ghost", "zombie")
GROUPS = ("star alliance", "order of the forest", "rebel enclave")
ELEMENTS = ("cold", "fire", "lightning", "poison")
MODIFIERS = ("grandmasters", "blessed", "shimmering", "gleaming", "fanatical", "mysterious", "soldiers",
             "arcane")
ITEMS = ("sword", "axe", "morningstar", "polearm", "knife", "katana", "cutlass", "spear")

H = W = 6
N_ACTIONS = 5
ACTION_NAMES = ("stay", "up", "down", "left", "right")
DELTAS = (0, -W, W, -1, 1)  # flat-index offsets of the actions

EMPTY, WALL, AGENT = 0, 1, 2
MONSTER_BASE = 3
ITEM_BASE = MONSTER_BASE + len(ELEMENTS) * len(MONSTERS)  # 39
N_IDS = ITEM_BASE + len(MODIFIERS) * len(ITEMS)  # 103


def monster_id(element: int, kind: int) -> int:
    return MONSTER_BASE + element * len(MONSTERS) + kind


def item_id(modifier: int, item: int) -> int:
    return ITEM_BASE + modifier * len(ITEMS) + item


ENTITY_NAMES: tuple[str, ...] = (("", "wall", "you")
                                 + tuple(f"{e} {m}" for e in ELEMENTS for m in MONSTERS)
                                 + tuple(f"{mo} {it}" for mo in MODIFIERS for it in ITEMS))
NAME_TO_ID = {n: i for i, n in enumerate(ENTITY_NAMES)}
#: the game's word vocabulary, id 0 padding: the words of every cell text (ids 1..31, unchanged since
#: v0), then the other words of the manual and task, so cell words and text share one vocabulary
WORDS: tuple[str, ...] = tuple(dict.fromkeys(
    ("<pad>", "wall", "you") + ELEMENTS + MONSTERS + MODIFIERS + ITEMS + ("beat", "are", "defeat", "the")
    + tuple(w for g in GROUPS for w in g.split())))
_WORD_ID = {w: i for i, w in enumerate(WORDS)}
#: [N_IDS, 2] word ids of each entity's text (0-padded)
ENTITY_WORDS = np.array([[_WORD_ID[w] for w in n.split()] + [0] * (2 - len(n.split())) for n in ENTITY_NAMES],
                        dtype=np.int16)
#: tokens per cell of the ``cell_words`` observation: the occupant's name, then the floor item's
NAME_TOKENS = 4


def _pair_words() -> np.ndarray:
    """[N_IDS, N_IDS, NAME_TOKENS] uint8: the words of a cell holding (occupant, floor item), packed
    to the left and 0-padded (so a lone item's name starts at token 0, as any name does)."""
    out = np.zeros((N_IDS, N_IDS, NAME_TOKENS), np.uint8)
    for a in range(N_IDS):
        for b in range(N_IDS):
            ws = [w for w in (*ENTITY_WORDS[a], *ENTITY_WORDS[b]) if w]
            out[a, b, :len(ws)] = ws
    return out


PAIR_WORDS = _pair_words()


def cell_words(symbols: np.ndarray) -> np.ndarray:
    """``[H, W, NAME_TOKENS]`` word ids (into ``WORDS``) of each cell's names, from a ``symbols`` grid."""
    return PAIR_WORDS[symbols[..., 0], symbols[..., 1]]

FREE_CELLS = tuple(r * W + c for r in range(1, H - 1) for c in range(1, W - 1))
_FREE = frozenset(FREE_CELLS)
# per cell: action mask (stay always valid; moves valid unless into a wall)
_MASKS = {p: np.array([True] + [(p + d) in _FREE for d in DELTAS[1:]], dtype=bool) for p in FREE_CELLS}
_NEIGHBOURS = {p: tuple(p + d for d in DELTAS[1:] if (p + d) in _FREE) for p in FREE_CELLS}

SPLITS = ("train", "dev", "test")
_SPLIT_INDEX = {"train": 0, "dev": 1, "test": 2}
_SPLIT_POOL = {"train": "train", "dev": "eval", "test": "eval"}

_CHARSET = string.ascii_lowercase + " ,."


def _allowed_facts():
    """Deterministic fact-level split:
    {'train'|'eval': (modifier -> allowed elements, kind -> allowed groups)}."""
    mods = list(range(len(MODIFIERS)))
    random.Random(2022).shuffle(mods)
    kinds = list(range(len(MONSTERS)))
    random.Random(2023).shuffle(kinds)
    ne, ng = len(ELEMENTS), len(GROUPS)
    mod_allowed = {"train": {}, "eval": {}}
    for i, m in enumerate(mods):
        b = i % ne
        mod_allowed["train"][m] = ((b) % ne, (b + 1) % ne)
        mod_allowed["eval"][m] = ((b + 2) % ne, (b + 3) % ne)
    kind_allowed = {"train": {}, "eval": {}}
    for i, k in enumerate(kinds):
        b = i % ng
        kind_allowed["train"][k] = ((b + 1) % ng, (b + 2) % ng)
        kind_allowed["eval"][k] = (b,)
    return mod_allowed, kind_allowed


def _pools():
    mod_allowed, kind_allowed = _allowed_facts()
    pools = {}
    for split in ("train", "eval"):
        mod_maps = []
        for choice in itertools.product(*(mod_allowed[split][m] for m in range(len(MODIFIERS)))):
            if len(set(choice)) == len(ELEMENTS):
                mod_maps.append(tuple(choice))
        kind_maps = []
        for choice in itertools.product(*(kind_allowed[split][k] for k in range(len(MONSTERS)))):
            if len(set(choice)) == len(GROUPS):
                kind_maps.append(tuple(choice))
        pools[split] = (tuple(mod_maps), tuple(kind_maps))
    return pools


#: {'train'|'eval': (modifier maps, kind maps)}; a modifier map is a tuple element-of-modifier,
#: a kind map a tuple group-of-kind
POOLS = _pools()


def facts(mod_map, kind_map) -> set[str]:
    """The manual facts of an assignment, as strings (for disjointness checks)."""
    return ({f"{MODIFIERS[m]} beat {ELEMENTS[e]}" for m, e in enumerate(mod_map)}
            | {f"{MONSTERS[k]} are {GROUPS[g]}" for k, g in enumerate(kind_map)})


def _reachable(start: int, goal: int, blocked) -> bool:
    seen = {start}
    frontier = [start]
    while frontier:
        nxt = []
        for p in frontier:
            for q in _NEIGHBOURS[p]:
                if q == goal:
                    return True
                if q not in seen and q not in blocked:
                    seen.add(q)
                    nxt.append(q)
        frontier = nxt
    return False


class Monster:
    __slots__ = ("alive", "element", "id", "kind", "name", "pos", "role")

    def __init__(self, pos, element, kind, role):
        self.pos, self.element, self.kind, self.role = pos, element, kind, role
        self.id = monster_id(element, kind)
        self.name = ENTITY_NAMES[self.id]
        self.alive = True


class Item:
    __slots__ = ("id", "kind", "modifier", "name", "role")

    def __init__(self, modifier, kind, role):
        self.modifier, self.kind, self.role = modifier, kind, role
        self.id = item_id(modifier, kind)
        self.name = ENTITY_NAMES[self.id]


class RtfmEnv(LddEnv):
    """RTFM, stage 1 (stationary monsters) or stage 2 (monsters chase the agent). See the module docstring."""

    fields: ClassVar[list] = []  # set below (needs ldd_data)
    #: moving onto an item while holding one leaves the held one on that cell (False: it is gone)
    swap_items: ClassVar[bool] = True

    def __init__(self, stage: int = 1, split: str = "train", max_steps: int = 80, time_penalty: float = 0.01,
                 move_prob: float = 0.25, render_mode: str | None = None, words: bool = False):
        if stage not in (1, 2):
            raise ValueError(f"stage must be 1 or 2, not {stage!r}")
        if split not in _SPLIT_INDEX:
            raise ValueError(f"split must be one of {SPLITS}, not {split!r}")
        self.stage, self.split = stage, split
        self.max_steps, self.time_penalty = int(max_steps), float(time_penalty)
        self.move_prob = float(move_prob)
        self.render_mode = render_mode
        self.words = bool(words)
        if self.words:  # an instance attribute: datasets recorded without words keep their fields
            self.fields = [*type(self).fields, CELL_WORDS_FIELD]
        self._mod_pool, self._kind_pool = POOLS[_SPLIT_POOL[split]]
        self.action_space = gym.spaces.Discrete(N_ACTIONS)

        def text(n):
            return gym.spaces.Text(n, min_length=0, charset=_CHARSET)

        spaces = {
            "symbols": gym.spaces.Box(0, N_IDS - 1, (H, W, 2), np.uint8),
            "manual": text(400), "task": text(40), "inventory": text(40),
            "action_mask": gym.spaces.Box(0, 1, (N_ACTIONS,), bool),
        }
        if self.words:
            spaces["cell_words"] = gym.spaces.Box(0, len(WORDS) - 1, (H, W, NAME_TOKENS), np.uint8)
        self.observation_space = gym.spaces.Dict(spaces)
        base = np.zeros((H, W, 2), np.uint8)
        base[0, :, 0] = base[-1, :, 0] = base[:, 0, 0] = base[:, -1, 0] = WALL
        self._walls = base
        self._rng = random.Random(0)
        self._grid = base.copy()
        self._occ = self._grid[:, :, 0].reshape(-1)  # views into the grid, indexed by flat cell
        self._flr = self._grid[:, :, 1].reshape(-1)
        self._done = True

    # ---------------------------------------------------------------- episode generation
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        episode_seed = int(self.np_random.integers(2 ** 62))
        rng = self._rng = random.Random(4 * episode_seed + _SPLIT_INDEX[self.split])
        mod_map, kind_map = self.mod_map, self.kind_map = self._assignment(rng)
        tg = rng.randrange(len(GROUPS))
        dg = rng.choice([g for g in range(len(GROUPS)) if g != tg])
        tk = rng.choice([k for k, g in enumerate(kind_map) if g == tg])
        dk = rng.choice([k for k, g in enumerate(kind_map) if g == dg])
        used = sorted(set(mod_map))
        te = rng.choice(used)
        de = rng.choice([e for e in used if e != te])
        gm = rng.choice([m for m, e in enumerate(mod_map) if e == te])
        bm = rng.choice([m for m, e in enumerate(mod_map) if e == de])
        gi, bi = self._item_kinds(rng)
        a, t, d, g, b = self._layout(rng)
        self.agent_pos = a
        self.agent_alive = True
        self.target = Monster(t, te, tk, "target")
        self.distractor = Monster(d, de, dk, "distractor")
        self.monsters = (self.target, self.distractor)
        self.items: dict[int, Item] = {g: Item(gm, gi, "good"), b: Item(bm, bi, "bad")}
        self.inventory: Item | None = None
        self.t = 0
        self._done = False
        self.won = self.lost = False
        self.reason = None
        # language
        self.task = f"defeat the {GROUPS[tg]}"
        self.manual = self._manual(rng, used, mod_map, kind_map)
        self._rebuild_grid()
        return self._obs(), self._info()

    # the draws a stage may change (each consumes the episode's rng in this order: assignment, item
    # kinds, layout, manual; rtfm-s1/s2 trajectories depend on it)
    def _assignment(self, rng: random.Random) -> tuple[tuple[int, ...], tuple[int, ...]]:
        return rng.choice(self._mod_pool), rng.choice(self._kind_pool)

    def _item_kinds(self, rng: random.Random) -> tuple[int, int]:
        return tuple(rng.sample(range(len(ITEMS)), 2))

    def _layout(self, rng: random.Random) -> tuple[int, ...]:
        while True:
            a, t, d, g, b = rng.sample(FREE_CELLS, 5)
            if _reachable(a, g, {t, d}) and _reachable(g, t, {d, b}):
                return a, t, d, g, b

    def _manual(self, rng: random.Random, used, mod_map, kind_map) -> str:
        sents = []
        for e in used:
            names = [MODIFIERS[m] for m, me in enumerate(mod_map) if me == e]
            rng.shuffle(names)
            sents.append(f"{', '.join(names)} beat {ELEMENTS[e]}.")
        for grp in range(len(GROUPS)):
            names = [MONSTERS[k] for k, kg in enumerate(kind_map) if kg == grp]
            rng.shuffle(names)
            sents.append(f"{', '.join(names)} are {GROUPS[grp]}.")
        rng.shuffle(sents)
        return " ".join(sents)

    def _rebuild_grid(self) -> None:
        self._grid[:] = self._walls
        for p, it in self.items.items():
            self._flr[p] = it.id
        for m in self.monsters:
            if m.alive:
                self._occ[m.pos] = m.id
        if self.agent_alive:
            self._occ[self.agent_pos] = AGENT

    def set_positions(self, agent, target, distractor, good=None, bad=None) -> dict[str, Any]:
        """Move the entities of the current episode to given (row, col) cells (tests, debugging).

        ``good`` / ``bad`` of None leave that item where it is; the inventory is emptied. Returns the
        new observation."""

        def cell(rc):
            return rc[0] * W + rc[1]

        items = {it.role: (p, it) for p, it in self.items.items()}
        if self.inventory is not None:
            items.setdefault(self.inventory.role, (None, self.inventory))
        self.inventory = None
        placed = {}
        for role, rc in (("good", good), ("bad", bad)):
            p, it = items[role]
            placed[cell(rc) if rc is not None else p] = it
        self.items = placed
        self.agent_pos, self.target.pos, self.distractor.pos = cell(agent), cell(target), cell(distractor)
        cells = [self.agent_pos, self.target.pos, self.distractor.pos, *placed]
        if len(set(cells)) != 5 or not set(cells) <= _FREE:
            raise ValueError(f"positions must be 5 distinct free cells: {cells}")
        self._rebuild_grid()
        return self._obs()

    # ---------------------------------------------------------------- dynamics
    def _fight(self, m: Monster) -> None:
        inv = self.inventory
        if inv is not None and self.mod_map[inv.modifier] == m.element:
            m.alive = False
            self._occ[m.pos] = EMPTY
            if m.role == "target":
                self.won, self.reason = True, "won"
            else:
                self.lost, self.reason = True, "killed_distractor"
        else:
            self.agent_alive = False
            if self._occ[self.agent_pos] == AGENT:
                self._occ[self.agent_pos] = EMPTY
            self.lost, self.reason = True, "died"
        self._done = True

    def step(self, action):
        if self._done:
            raise RuntimeError("step() called on a finished episode; call reset()")
        action = int(action)
        self.t += 1
        a = self.agent_pos
        dest = a + DELTAS[action] if 0 <= action < N_ACTIONS else a
        if dest != a and dest in _FREE:
            occ = self._occ[dest]
            if occ >= MONSTER_BASE:
                self._fight(self.target if self.target.pos == dest else self.distractor)
            else:
                self._occ[a] = EMPTY
                self._occ[dest] = AGENT
                self.agent_pos = dest
                item = self.items.pop(dest, None)
                if item is not None:
                    old = self.inventory
                    self.inventory = item
                    if old is not None and self.swap_items:
                        self.items[dest] = old
                        self._flr[dest] = old.id
                    else:
                        self._flr[dest] = EMPTY
        if not self._done and self.stage >= 2:
            rng = self._rng
            for m in self.monsters:
                if rng.random() < self.move_prob:
                    self._move_monster(m, rng)
                    if self._done:
                        break
        if not self._done and self.t >= self.max_steps:
            self.lost, self.reason, self._done = True, "timeout", True
        if self._done:
            reward = 1.0 if self.won else -1.0
        else:
            reward = -self.time_penalty
        return self._obs(), reward, self._done, False, self._info()

    def _move_monster(self, m: Monster, rng: random.Random) -> None:
        ar, ac = divmod(self.agent_pos, W)
        r, c = divmod(m.pos, W)
        dist = abs(r - ar) + abs(c - ac)
        other = self.distractor if m is self.target else self.target
        best = [q for q in _NEIGHBOURS[m.pos]
                if q != other.pos and abs(q // W - ar) + abs(q % W - ac) < dist]
        if not best:
            return
        q = best[0] if len(best) == 1 else rng.choice(best)
        if q == self.agent_pos:
            self._fight(m)
            return
        self._occ[m.pos] = EMPTY
        self._occ[q] = m.id
        m.pos = q

    # ---------------------------------------------------------------- views
    def _obs(self) -> dict[str, Any]:
        mask = _MASKS[self.agent_pos].copy()
        obs = {"symbols": self._grid.copy(), "manual": self.manual, "task": self.task,
               "inventory": self.inventory.name if self.inventory is not None else "",
               "action_mask": mask}
        if self.words:
            obs["cell_words"] = cell_words(self._grid)
        return obs

    def _info(self) -> dict[str, Any]:
        return {"won": self.won, "lost": self.lost, "reason": self.reason, "steps": self.t}

    def episode_values(self) -> dict[str, Any]:
        return {"manual": self.manual, "task": self.task}

    def render(self) -> str:
        marks = {}
        legend = []
        for i, m in enumerate(self.monsters):
            if m.alive:
                marks[m.pos] = f"M{i}"
                legend.append(f"M{i} {m.name} ({m.role})")
        for i, (p, it) in enumerate(sorted(self.items.items())):
            if p not in marks and p != self.agent_pos:
                marks[p] = f"i{i}"
            legend.append(f"i{i} {it.name} ({it.role}) at {divmod(p, W)}")
        if self.agent_alive:
            marks[self.agent_pos] = "@@"
        rows = []
        for r in range(H):
            rows.append("".join("##" if (r * W + c) not in _FREE else marks.get(r * W + c, "..")
                                for c in range(W)))
        inv = self.inventory.name if self.inventory is not None else "nothing"
        head = f"step {self.t}/{self.max_steps}  task: {self.task}  holding: {inv}"
        if self.reason:
            head += f"  [{self.reason}]"
        return "\n".join([head] + rows + legend + [f"manual: {self.manual}"])


#: the ``cell_words`` dataset field (set below); its description ends with the vocabulary, id order
CELL_WORDS_FIELD = None
WORDS_MARK = "; words: "


def _declare_fields():
    global CELL_WORDS_FIELD
    from ldd_data.format.schema import FieldSpec
    CELL_WORDS_FIELD = FieldSpec(
        "cell_words", "uint8", (H, W, NAME_TOKENS), "grid",
        "word ids per cell: its occupant's name, then its floor item's, 0-padded (the words of the text's "
        f"vocabulary, so a model can embed them with the manual's table){WORDS_MARK}{' '.join(WORDS)}")
    RtfmEnv.fields = [
        FieldSpec("symbols", "uint8", (H, W, 2), "grid",
                  "entity ids per cell: layer 0 occupant (empty/wall/agent/monster), layer 1 floor item; "
                  "see ldd_envs.rtfm.ENTITY_NAMES"),
        FieldSpec("inventory", "string", (), "text", "name of the equipped item, or empty"),
    ]


_declare_fields()
