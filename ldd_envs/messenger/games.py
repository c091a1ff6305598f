"""Role assignments (which entity is enemy, message, goal) per split.

With ``games_path`` pointing at the original ``games.json`` (MIT, H. J. Austin Wang 2021) the
published splits are used exactly: that file maps a split name to a list of
``[enemy, message, goal]`` entity-name triples. Our split names map onto its keys as
``train`` -> ``train_multi_comb`` + ``train_single_comb`` (the union, each game equally likely,
as the original trains on both), ``train_mc`` -> ``train_multi_comb``, ``train_sc`` ->
``train_single_comb``, ``val`` -> ``val``, ``test`` -> ``test``.

Without that file the package uses its own fallback: the 1320 ordered triples of distinct
entities split by a fixed seeded permutation into 32 test, 32 val and 1256 train games. That is
*not* the published assignment (which this package does not ship); pass ``games_path`` for that.
"""
from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np

from .vocab import ENTITY_NAMES

SPLITS = ("train", "train_mc", "train_sc", "val", "test")
_JSON_KEYS = {"train": ("train_multi_comb", "train_single_comb"), "train_mc": ("train_multi_comb",),
              "train_sc": ("train_single_comb",), "val": ("val",), "test": ("test",)}
# split -> which text_*.json file its crowd-written sentences come from
TEXT_FILE = {"train": "text_train.json", "train_mc": "text_train.json", "train_sc": "text_train.json",
             "val": "text_val.json", "test": "text_test.json"}


def _check_split(split: str) -> None:
    if split not in SPLITS:
        raise ValueError(f"split {split!r}: use one of {SPLITS}")


def load_games(split: str, games_path: str | Path | None = None) -> list[tuple[str, str, str]]:
    """The (enemy, message, goal) triples of ``split``."""
    _check_split(split)
    if games_path is not None:
        data = json.loads(Path(games_path).read_text())
        games = [tuple(g) for key in _JSON_KEYS[split] for g in data[key]]
        for g in games:
            if len(g) != 3 or len(set(g)) != 3 or not set(g) <= set(ENTITY_NAMES):
                raise ValueError(f"{games_path}: bad game {g!r} in split {split}")
        return games
    return fallback_games(split)


def fallback_games(split: str) -> list[tuple[str, str, str]]:
    _check_split(split)
    triples = list(itertools.permutations(ENTITY_NAMES, 3))
    order = np.random.default_rng(20220520).permutation(len(triples))
    test, val, train = order[:32], order[32:64], order[64:]
    pick = {"test": test, "val": val, "train": train, "train_mc": train, "train_sc": train}[split]
    return [triples[i] for i in sorted(pick)]
