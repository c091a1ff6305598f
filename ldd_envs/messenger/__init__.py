"""Messenger (Hanjie et al. 2021), stages 1 and 2, written from the published rules.

Ids: ``messenger-stage1`` and ``messenger-stage2`` (``ldd_envs.make(id, split=..., text_path=...,
games_path=...)``), and ``messenger-stage1-upstream`` / ``messenger-stage2-upstream``, the same games as
the original code runs them (level files, half/half training games, timeout -1; ``upstream.py``);
all have the scripted expert ``MessengerExpert``. See ``env.py`` for the rules.
"""
from __future__ import annotations

from .env import FIELDS, MessengerEnv, MessengerStage1, MessengerStage2
from .expert import MessengerExpert
from .games import SPLITS, load_games
from .levels import Levels, StartState, Variant, load_levels
from .text import CrowdText, GeneratedText
from .upstream import MessengerStage1Upstream, MessengerStage2Upstream
from .vocab import ENTITY_ID, ENTITY_NAMES, NO_MESSAGE_ID, WITH_MESSAGE_ID

__all__ = ["FIELDS", "MessengerEnv", "MessengerStage1", "MessengerStage2", "MessengerExpert", "SPLITS",
           "load_games", "CrowdText", "GeneratedText", "ENTITY_ID", "ENTITY_NAMES", "NO_MESSAGE_ID",
           "WITH_MESSAGE_ID", "Levels", "StartState", "Variant", "load_levels", "MessengerStage1Upstream",
           "MessengerStage2Upstream"]

from .. import register  # noqa: E402

register("messenger-stage1", "ldd_envs.messenger.env:MessengerStage1",
         expert="ldd_envs.messenger.expert:MessengerExpert")
register("messenger-stage2", "ldd_envs.messenger.env:MessengerStage2",
         expert="ldd_envs.messenger.expert:MessengerExpert")
register("messenger-stage1-upstream", "ldd_envs.messenger.upstream:MessengerStage1Upstream",
         expert="ldd_envs.messenger.expert:MessengerExpert")
register("messenger-stage2-upstream", "ldd_envs.messenger.upstream:MessengerStage2Upstream",
         expert="ldd_envs.messenger.expert:MessengerExpert")
