"""NetHack key policies shared by the recorder (``record nethack``) and the NetHack environment.

``random`` presses any key NLE accepts; ``walk`` moves with the vi keys, searches and picks up, and
answers prompts (Return at --More--, Escape at questions) so that games move on.
"""
from __future__ import annotations

import numpy as np

ENV_ID = "NetHackChallenge-v0"
CHARACTER = "mon-hum-neu-mal"  # the paper's human monk
POLICIES = ("random", "walk")
WALK_KEYS = [ord(c) for c in "hjklyubn"] + [ord("s"), ord(",")]
RETURN, ESCAPE = 13, 27


def choose_action(policy: str, rng: np.random.Generator, chars: np.ndarray, keys: list[int],
                  index_of: dict[int, int], walk: list[int]) -> int:
    """Index of the next action in NLE's action list."""
    if policy == "random":
        return int(rng.integers(len(keys)))
    if b"--More--" in chars.tobytes() and RETURN in index_of:
        return index_of[RETURN]
    top = chars[0].tobytes()
    if (b"[yn" in top or b"What do you want" in top) and ESCAPE in index_of:
        return index_of[ESCAPE]
    return walk[int(rng.integers(len(walk)))]
