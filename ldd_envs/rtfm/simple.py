"""``rtfm-simple-v0``: the RTFM stage the LDD and SILG code trained on (upstream RTFM's
``GroupsSimpleStationary``, SILG's ``rtfm_train_s1`` / ``rtfm_test_s1``), rebuilt from its rules.

What differs from :class:`~ldd_envs.rtfm.env.RtfmEnv` stage 1 (``rtfm-s1-v0``), each as upstream:

* Vocabulary: the first 3 monster kinds (wolf, jaguar, panther) and the first 4 modifiers (grandmasters,
  blessed, shimmering, gleaming), so one monster per group and one modifier per element; all 8 item
  kinds. Entity ids are those of ``rtfm-s1-v0`` (a subset of them occurs).
* Splits: an assignment is a whole pair (monster -> group bijection, modifier -> element bijection):
  3! x 4! = 144. They are listed in a fixed order, shuffled with ``random.Random(0)`` and cut in half:
  the first 72 are ``train``, the other 72 ``dev`` and ``test`` (upstream's ``...Dev`` task, config 1).
  Single facts recur across splits (there are only 9 + 16 of them); whole assignments never do.
* Manual: fixed order (upstream's ``shuffle_wiki=False``): the four "<modifier> beat <element>."
  facts by element (cold, fire, lightning, poison), then the three "<monster> are <group>." facts by
  group name in alphabetical order.
* Items: the good and the bad item's kinds are drawn independently (they may be the same kind).
  Picking up an item while holding one replaces it: the held one is gone (no swap).
* Layout: the 5 entities on uniformly drawn distinct free cells, with no winnability check.
* Reward and limits (SILG's wrapper): -0.02 on every non-final step; +1 for killing the target, -1 for
  any other end; the episode ends when more than 80 steps were taken, so the 81st action is the last
  (``max_steps=81``).
* The ``cell_words`` observation is on (``words=True``).
"""
from __future__ import annotations

import itertools
import random

from .env import _SPLIT_POOL, ELEMENTS, FREE_CELLS, GROUPS, ITEMS, MODIFIERS, MONSTERS, RtfmEnv

N_MONSTERS, N_MODIFIERS = 3, 4
SIMPLE_MONSTERS = MONSTERS[:N_MONSTERS]
SIMPLE_MODIFIERS = MODIFIERS[:N_MODIFIERS]


def _assignments() -> dict[str, tuple[tuple[tuple[int, ...], tuple[int, ...]], ...]]:
    """{'train'|'eval': assignments}; an assignment is (element of each modifier, group of each kind)."""
    every = [(mods, kinds) for kinds in itertools.permutations(range(len(GROUPS)))
             for mods in itertools.permutations(range(len(ELEMENTS)))]
    random.Random(0).shuffle(every)
    half = len(every) // 2
    return {"train": tuple(every[:half]), "eval": tuple(every[half:])}


#: {'train'|'eval': 72 assignments each}
ASSIGNMENTS = _assignments()


class RtfmSimpleEnv(RtfmEnv):
    """Upstream RTFM ``GroupsSimpleStationary`` (SILG's ``rtfm_*_s1``); see the module docstring."""

    swap_items = False

    def __init__(self, split: str = "train", max_steps: int = 81, time_penalty: float = 0.02,
                 render_mode: str | None = None, words: bool = True):
        super().__init__(stage=1, split=split, max_steps=max_steps, time_penalty=time_penalty,
                         render_mode=render_mode, words=words)
        self._pool = ASSIGNMENTS[_SPLIT_POOL[split]]

    def _assignment(self, rng: random.Random):
        return rng.choice(self._pool)

    def _item_kinds(self, rng: random.Random) -> tuple[int, int]:
        return rng.randrange(len(ITEMS)), rng.randrange(len(ITEMS))

    def _layout(self, rng: random.Random) -> tuple[int, ...]:
        return tuple(rng.sample(FREE_CELLS, 5))

    def _manual(self, rng: random.Random, used, mod_map, kind_map) -> str:
        beat = [f"{MODIFIERS[m]} beat {ELEMENTS[e]}." for e in sorted(used)
                for m, me in enumerate(mod_map) if me == e]
        are = [f"{MONSTERS[k]} are {GROUPS[g]}." for g in sorted(range(len(GROUPS)), key=GROUPS.__getitem__)
               for k, kg in enumerate(kind_map) if kg == g]
        return " ".join(beat + are)
