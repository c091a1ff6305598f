"""Messenger as the original code runs it (messenger-emma ``StageOne`` / ``StageTwo`` with the training
scripts of messenger-emma and language-dynamics-distillation), beside the ids recorded datasets use.

``messenger-stage1-upstream`` and ``messenger-stage2-upstream`` are :class:`~.env.MessengerEnv` with:

* ``timeout_mode="replace"``: a step that reaches the limit without winning scores -1 (the training
  scripts' ``if t == max_steps - 1 and reward != 1: reward = -1``); the old ids add -1 instead;
* ``train_sampling="half"``: split ``train`` draws each reset's game from ``train_single_comb`` or
  ``train_multi_comb`` with probability 1/2 each (``TwoEnvWrapper(stage, "train-sc", "train-mc")``);
* stage 1: ``manual_rule="upstream"`` (sentences in role order, from immovable + unknown);
* stage 2: the level files: when ``text_path`` is a folder holding ``vgdl/`` (as
  ``../shared/data/messenger`` does) or ``levels_path`` names one, the 24 start states and the
  movement variants (``stage_2`` for train / val, ``stage_2_nd`` for test) come from it. Without them
  the generator of ``env.py`` is used and ``info["layout"]`` says ``generated``.

* ``movement_rule="vgdl"``: chasers and fleers move as py-vgdl's ``Chaser`` / ``Fleeing`` choose
  (one of the directions that close in / get away, any direction when none does).

They also give ``manual_sentence_len [3]`` (words per manual sentence, in the manual's order), so the
EMMA encoder can cut the tokenised manual into upstream's list of sentences.

Step limits stay those of messenger-emma's training scripts: 4 (stage 1, the script's default) and 64
(``training/stage_2/stage_2.sh``). The LDD README ran both stages with ``--max_steps 10``: pass
``max_steps=10`` for that.
"""
from __future__ import annotations

from pathlib import Path

from .env import MessengerEnv

UPSTREAM = {"timeout_mode": "replace", "train_sampling": "half", "sentence_lengths": True,
            "movement_rule": "vgdl"}


def _levels_in(text_path) -> str | None:
    if text_path is None:
        return None
    folder = Path(text_path) / "vgdl"
    return str(folder) if Path(text_path).is_dir() and folder.is_dir() else None


class MessengerStage1Upstream(MessengerEnv):
    def __init__(self, **kwargs):
        super().__init__(stage=1, **{**UPSTREAM, "manual_rule": "upstream", **kwargs})


class MessengerStage2Upstream(MessengerEnv):
    def __init__(self, **kwargs):
        kwargs.setdefault("levels_path", _levels_in(kwargs.get("text_path")))
        super().__init__(stage=2, **{**UPSTREAM, **kwargs})
