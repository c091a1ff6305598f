"""RTFM (Zhong et al. 2020) from its published rules, with a scripted oracle expert.

Rules, ids and splits: see the docstring of :mod:`ldd_envs.rtfm.env`. Importing this package
registers ``rtfm-simple-v0`` (upstream RTFM's ``GroupsSimpleStationary``, the stage LDD and SILG
trained on: 3 monsters, 4 modifiers, whole assignments split train/eval; :mod:`ldd_envs.rtfm.simple`),
``rtfm-s1-v0`` (stage 1, stationary monsters, all 9 monsters and 8 modifiers, facts split) and
``rtfm-s2-v0`` (stage 2, monsters chase the agent); all take ``split=`` ("train", "dev", "test") and
``words=True`` adds the ``cell_words`` observation (on by default for ``rtfm-simple-v0``).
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
                  NAME_TOKENS,
                  POOLS,
                  SPLITS,
                  WORDS,
                  RtfmEnv,
                  cell_words,
                  facts,
)
from .expert import RtfmExpert, parse_manual
from .simple import ASSIGNMENTS, RtfmSimpleEnv

register("rtfm-simple-v0", "ldd_envs.rtfm.simple:RtfmSimpleEnv", expert="ldd_envs.rtfm.expert:RtfmExpert")
register("rtfm-s1-v0", "ldd_envs.rtfm.env:RtfmEnv", expert="ldd_envs.rtfm.expert:RtfmExpert", stage=1)
register("rtfm-s2-v0", "ldd_envs.rtfm.env:RtfmEnv", expert="ldd_envs.rtfm.expert:RtfmExpert", stage=2)

__all__ = [
                  "ACTION_NAMES",
                  "ASSIGNMENTS",
                  "ELEMENTS",
                  "ENTITY_NAMES",
                  "ENTITY_WORDS",
                  "GROUPS",
                  "ITEMS",
                  "MODIFIERS",
                  "MONSTERS",
                  "NAME_TOKENS",
                  "NAME_TO_ID",
                  "N_ACTIONS",
                  "N_IDS",
                  "POOLS",
                  "SPLITS",
                  "WORDS",
                  "RtfmEnv",
                  "RtfmExpert",
                  "RtfmSimpleEnv",
                  "cell_words",
                  "facts",
                  "parse_manual",
]
