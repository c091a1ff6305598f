"""The manual: one sentence per entity (enemy, message, goal), shuffled.

Two sources of sentences:

* ``CrowdText``: the original crowd-written descriptions, ``text_{train,val,test}.json`` files
  shaped ``entity -> role -> movement ("chaser", "fleeing", "immovable", "unknown") -> [sentences]``.
* ``GeneratedText`` (the default): descriptions written here from templates. An entity is
  only ever named by a synonym ("the jet", "the aircraft" for the airplane), never by its
  symbol name, so a model must ground the words, not match strings.

Either way a sentence states no movement with probability ``no_movement_p`` (0.15 as in the
original): the crowd source then uses the ``unknown`` list, the generator leaves the movement out.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .vocab import ENTITY_NAMES

SYNONYMS = {
    "airplane": ("the jet", "the aircraft", "the airliner"),
    "mage": ("the wizard", "the sorcerer", "the spellcaster"),
    "dog": ("the hound", "the puppy", "the canine"),
    "bird": ("the sparrow", "the feathered creature", "the hawk"),
    "fish": ("the trout", "the finned creature", "the salmon"),
    "scientist": ("the researcher", "the chemist", "the professor"),
    "thief": ("the burglar", "the crook", "the pickpocket"),
    "ship": ("the boat", "the vessel", "the sailboat"),
    "ball": ("the orb", "the sphere", "the round toy"),
    "robot": ("the android", "the automaton", "the droid"),
    "queen": ("the monarch", "the empress", "the royal lady"),
    "sword": ("the blade", "the saber", "the long knife"),
}

# verb phrases; every sentence is "<synonym> <role phrase>" plus, unless omitted, the movement
ROLE_PHRASES = {
    "enemy": ("is a deadly enemy", "is dangerous and will kill you", "is the foe you must avoid",
              "is lethal to touch", "is an opponent to stay away from"),
    "message": ("has the secret message", "carries the important note", "holds the classified document",
                "is the one with the message you must fetch", "has the letter you need to pick up"),
    "goal": ("is the goal", "is the receiver of the message", "is where the message has to be delivered",
             "is the destination you must reach with the message", "is waiting for the message"),
}
MOVEMENT_PHRASES = {
    "chaser": ("chases you", "is coming after you", "pursues you", "heads toward you"),
    "fleeing": ("runs away from you", "flees from you", "keeps moving away from you", "avoids you"),
    "immovable": ("does not move", "stays still", "is stationary", "never moves"),
}
# (template with movement, template without): {s} synonym, {r} role phrase, {m} movement phrase
FORMS = ("{s} {r} and {m}.", "{s}, which {m}, {r}.", "{s} {m}; it {r}.")
NO_MOVE_FORMS = ("{s} {r}.", "watch out: {s} {r}.", "{s} {r}, remember that.")


class GeneratedText:
    name = "generated"

    def __init__(self, no_movement_p: float = 0.15):
        self.no_movement_p = no_movement_p

    def sentence(self, rng: np.random.Generator, entity: str, role: str, movement: str) -> str:
        s = SYNONYMS[entity][rng.integers(len(SYNONYMS[entity]))]
        r = ROLE_PHRASES[role][rng.integers(len(ROLE_PHRASES[role]))]
        if rng.random() < self.no_movement_p:
            text = NO_MOVE_FORMS[rng.integers(len(NO_MOVE_FORMS))].format(s=s, r=r)
        else:
            m = MOVEMENT_PHRASES[movement][rng.integers(len(MOVEMENT_PHRASES[movement]))]
            text = FORMS[rng.integers(len(FORMS))].format(s=s, r=r, m=m)
        return text[0].upper() + text[1:]


class CrowdText:
    """Sentences from an original ``text_*.json`` file (taken by path, never copied)."""

    name = "crowd"

    def __init__(self, path: str | Path, no_movement_p: float = 0.15):
        self.path = Path(path)
        self.no_movement_p = no_movement_p
        self.descriptions = json.loads(self.path.read_text())
        missing = set(ENTITY_NAMES) - set(self.descriptions)
        if missing:
            raise ValueError(f"{self.path}: no descriptions for {sorted(missing)}")

    def pool(self, entity: str, role: str, movement: str, no_movement: bool) -> list[str]:
        d = self.descriptions[entity][role]
        first, second = (d.get("unknown", []), d.get(movement, [])) if no_movement else \
                        (d.get(movement, []), d.get("unknown", []))
        # fall back to the other list when one is empty (the files have a few empty lists)
        return first or second

    def sentence(self, rng: np.random.Generator, entity: str, role: str, movement: str) -> str:
        pool = self.pool(entity, role, movement, rng.random() < self.no_movement_p)
        if not pool:
            raise ValueError(f"{self.path}: no sentence for {entity} as {role} ({movement})")
        return pool[rng.integers(len(pool))]


def stage1_manual(source, rng: np.random.Generator, game: tuple[str, str, str]) -> list[str]:
    """Stage 1 as the original ``StageOne``: enemy, message, goal in that order (not shuffled), each
    sentence drawn from the entity's ``immovable`` and ``unknown`` sentences together (crowd text);
    the generator describes the entities as immovable, leaving the movement out as it always does."""
    out = []
    for entity, role in zip(game, ("enemy", "message", "goal")):
        if isinstance(source, CrowdText):
            d = source.descriptions[entity][role]
            pool = list(d.get("immovable", [])) + list(d.get("unknown", []))
            if not pool:
                raise ValueError(f"{source.path}: no immovable or unknown sentence for {entity} as {role}")
            out.append(pool[rng.integers(len(pool))])
        else:
            out.append(source.sentence(rng, entity, role, "immovable"))
    return out


def make_manual(source, rng: np.random.Generator, game: tuple[str, str, str],
                movements: tuple[str, str, str]) -> list[str]:
    """Three sentences (enemy, message, goal) in a random order."""
    sents = [source.sentence(rng, e, r, m) for e, r, m in zip(game, ("enemy", "message", "goal"), movements)]
    return [sents[i] for i in rng.permutation(3)]
