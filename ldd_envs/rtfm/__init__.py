"""RTFM (Zhong et al. 2020) from its published rules, with a scripted oracle expert.

Rules, ids and splits: see the docstring of :mod:`ldd_envs.rtfm.env`. Importing this package
registers ``rtfm-s1-v0`` (stage 1, stationary monsters) and ``rtfm-s2-v0`` (stage 2, monsters
chase the agent); both take ``split=`` ("train", "dev", "test") and the other
:class:`RtfmEnv` arguments.
"""
from __future__ import annotations

from .. import register
from .env import (
                  ACTION_NAMES,
                  ELEMENTS,
                  ENTITY_NAMES,
                  ENTITY_WORDS,
                  GROUPS,
                  ITEMS,
                  MODIFIERS,
                  MONSTERS,
                  N_ACTIONS,
                  N_IDS,
                  NAME_TO_ID,
                  POOLS,
                  SPLITS,
                  WORDS,
                  RtfmEnv,
                  facts,
)
from .expert import RtfmExpert, parse_manual

register("rtfm-s1-v0", "ldd_envs.rtfm.env:RtfmEnv", expert="ldd_envs.rtfm.expert:RtfmExpert", stage=1)
register("rtfm-s2-v0", "ldd_envs.rtfm.env:RtfmEnv", expert="ldd_envs.rtfm.expert:RtfmExpert", stage=2)

__all__ = [
                  "ACTION_NAMES",
                  "ELEMENTS",
                  "ENTITY_NAMES",
                  "ENTITY_WORDS",
                  "GROUPS",
                  "ITEMS",
                  "MODIFIERS",
                  "MONSTERS",
                  "NAME_TO_ID",
                  "N_ACTIONS",
                  "N_IDS",
                  "POOLS",
                  "SPLITS",
                  "WORDS",
                  "RtfmEnv",
                  "RtfmExpert",
                  "facts",
                  "parse_manual",
]
