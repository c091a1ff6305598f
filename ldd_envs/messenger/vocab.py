"""Entity names, symbol ids, actions and movement types of Messenger.

Symbol ids follow the original package (0 background, 1 dirt and 14 wall unused here, entities
2..13 in the original order, 15 agent without the message, 16 agent with the message), so grids
are comparable with EMMA-style observations.
"""
from __future__ import annotations

# the original order, which fixes the ids
ENTITY_NAMES = ("airplane", "mage", "dog", "bird", "fish", "scientist", "thief",
                "ship", "ball", "robot", "queen", "sword")
ENTITY_ID = {name: i + 2 for i, name in enumerate(ENTITY_NAMES)}
ID_ENTITY = {i: n for n, i in ENTITY_ID.items()}
BACKGROUND_ID = 0
NO_MESSAGE_ID = 15
WITH_MESSAGE_ID = 16

ROLES = ("enemy", "message", "goal")
MOVEMENTS = ("chaser", "fleeing", "immovable")

# actions: index -> (dy, dx)
ACTION_NAMES = ("stay", "up", "down", "left", "right")
STAY, UP, DOWN, LEFT, RIGHT = range(5)
DELTAS = ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1))

# render characters
RENDER_CHAR = {"airplane": "p", "mage": "m", "dog": "d", "bird": "b", "fish": "f", "scientist": "s",
               "thief": "t", "ship": "h", "ball": "o", "robot": "r", "queen": "q", "sword": "w"}
