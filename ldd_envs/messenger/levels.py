"""The original stage-2 level files: hand-made start states and movement variants (VGDL).

A levels folder (``../shared/data/messenger/vgdl``, MIT, from messenger-emma) holds ``stage_2/`` (the
training dynamics, used for the train and validation splits) and ``stage_2_nd/`` ("new dynamics",
used for the test split), each with

* ``init_states/init_state_N.txt``: a 10x10 map, one character a cell: ``.`` floor, ``E`` enemy,
  ``M`` message, ``G`` goal, ``X`` the agent without the message, ``Y`` the agent with it;
* ``variants/dom_N.txt``: a VGDL game description; its sprite set gives each role (``enemy``,
  ``message``, ``goal``) one movement class (``Chaser``, ``Fleeing``, ``Immovable``) and a ``speed``.

Only what the environment uses is read: the map, and each role's movement class and speed (the
interaction and termination sets of these files are the rules ``env.py`` implements). Anything else
in a map (walls ``W`` included: no file has them) is refused with the file and the cell named.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from .vocab import ROLES

H = W = 10
SPLIT_FOLDER = {"train": "stage_2", "train_mc": "stage_2", "train_sc": "stage_2", "val": "stage_2",
                "test": "stage_2_nd"}
_ROLE_CHAR = {"E": "enemy", "M": "message", "G": "goal"}
_MOVEMENT = {"chaser": "chaser", "fleeing": "fleeing", "immovable": "immovable"}
# a sprite-set line "<role> > <Class> key=value ..."; "no_message > ..." is a different sprite
_SPRITE = re.compile(r"^\s*(enemy|message|goal)\s*>\s*(\w+)(.*)$")
_SPEED = re.compile(r"\bspeed\s*=\s*([0-9.]+)")


@dataclass(frozen=True)
class StartState:
    name: str                                        # file stem, e.g. init_state_3
    agent: tuple[int, int]                           # (y, x)
    has_message: bool                                # ``Y`` rather than ``X``
    positions: tuple[tuple[int, int], ...]           # (y, x) of enemy, message, goal


@dataclass(frozen=True)
class Variant:
    name: str                                        # file stem, e.g. dom_4
    movements: tuple[str, str, str]                  # of enemy, message, goal
    speeds: tuple[float, float, float]


def _sort_key(p: Path):
    digits = re.findall(r"\d+", p.stem)
    return (int(digits[-1]) if digits else -1, p.name)


def read_start_state(path: str | Path) -> StartState:
    path = Path(path)
    rows = [r for r in path.read_text().splitlines() if r.strip()]
    if len(rows) != H or any(len(r) != W for r in rows):
        raise ValueError(f"{path}: a start state is {H} rows of {W} characters, "
                         f"got {len(rows)} rows of lengths {sorted({len(r) for r in rows})}")
    agent, has_message, found = None, False, {}
    for y, row in enumerate(rows):
        for x, ch in enumerate(row):
            if ch == ".":
                continue
            if ch in "XY":
                if agent is not None:
                    raise ValueError(f"{path}: a second agent at row {y}, column {x}")
                agent, has_message = (y, x), ch == "Y"
            elif ch in _ROLE_CHAR:
                role = _ROLE_CHAR[ch]
                if role in found:
                    raise ValueError(f"{path}: a second {role} ({ch!r}) at row {y}, column {x}")
                found[role] = (y, x)
            else:
                raise ValueError(f"{path}: unsupported character {ch!r} at row {y}, column {x} "
                                 f"(use . E M G X Y)")
    missing = [r for r in ROLES if r not in found] + (["agent (X or Y)"] if agent is None else [])
    if missing:
        raise ValueError(f"{path}: no {', '.join(missing)} in the map")
    return StartState(path.stem, agent, has_message, tuple(found[r] for r in ROLES))


def read_variant(path: str | Path) -> Variant:
    path = Path(path)
    moves, speeds = {}, {}
    for line in path.read_text().splitlines():
        m = _SPRITE.match(line)
        if m is None or m.group(1) in moves:
            continue
        role, cls, rest = m.group(1), m.group(2).lower(), m.group(3)
        if cls not in _MOVEMENT:
            raise ValueError(f"{path}: {role} has movement class {m.group(2)!r}; "
                             f"supported: Chaser, Fleeing, Immovable")
        moves[role] = _MOVEMENT[cls]
        s = _SPEED.search(rest)
        speeds[role] = float(s.group(1)) if s else 1.0
    missing = [r for r in ROLES if r not in moves]
    if missing:
        raise ValueError(f"{path}: no sprite line for {', '.join(missing)} (e.g. 'enemy > Chaser speed=0.5')")
    return Variant(path.stem, tuple(moves[r] for r in ROLES), tuple(speeds[r] for r in ROLES))


@dataclass(frozen=True)
class Levels:
    """The start states and variants of one folder (``stage_2`` or ``stage_2_nd``)."""
    folder: Path
    start_states: tuple[StartState, ...]
    variants: tuple[Variant, ...]


def load_levels(root: str | Path, split: str) -> Levels:
    """The levels of ``split``: ``<root>/stage_2`` for train and validation, ``<root>/stage_2_nd`` for
    test."""
    if split not in SPLIT_FOLDER:
        raise ValueError(f"split {split!r}: use one of {tuple(SPLIT_FOLDER)}")
    folder = Path(root) / SPLIT_FOLDER[split]
    states = sorted((folder / "init_states").glob("*.txt"), key=_sort_key)
    variants = sorted((folder / "variants").glob("*.txt"), key=_sort_key)
    if not states or not variants:
        raise ValueError(f"{folder}: no level files (expected init_states/*.txt and variants/*.txt)")
    return Levels(folder, tuple(read_start_state(p) for p in states),
                  tuple(read_variant(p) for p in variants))
