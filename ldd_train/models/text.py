"""Text-only encoder (ALFWorld / TextWorld): the observation, the goal and the commands on offer
are encoded by their own bi-GRUs; the summaries are fused and fed to an optional recurrent core.
The observation's per-token features are the "cells" a dynamics decoder turns into the next
observation's tokens, one position per cell."""
from __future__ import annotations

import torch
from torch import nn

from .base import Core, Encoder, EncoderOutput, FieldInfo, TextEncoder, encode_distinct

GOAL_FIELDS = ("goal", "task", "instruction")
COMMAND_FIELDS = ("admissible",)


class TextOnlyEncoder(Encoder):
    name = "text"

    def __init__(self, fields: dict[str, FieldInfo], observation: str = "observation", emb: int = 32,
                 text_hidden: int = 64, hidden: int = 128, recurrent: bool = True):
        super().__init__()
        texts = [n for n, f in fields.items() if f.kind in ("text", "episode_text") and f.vocab_size]
        if observation not in texts:
            raise ValueError(f"the text encoder needs a text field {observation!r}; text fields: {texts}")
        self.observation = observation
        self.goal = [n for n in texts if n in GOAL_FIELDS]
        self.commands = [n for n in texts if n in COMMAND_FIELDS]
        self.others = [n for n in texts if n != observation and n not in self.goal and n not in self.commands]
        self.inputs = tuple([observation] + self.goal + self.commands + self.others)
        self.text = nn.ModuleDict({n: TextEncoder(fields[n].vocab_size, emb, text_hidden)
                                   for n in self.inputs})
        self.fuse = nn.Sequential(nn.Linear(2 * text_hidden * len(self.inputs), hidden), nn.ReLU())
        self.core = Core(hidden, hidden) if recurrent else None
        self.rep_dim, self.cell_dim = hidden, 2 * text_hidden

    @staticmethod
    def wants(available: dict[str, str]) -> list[str]:
        return [n for n, k in available.items()
                if (n == "observation" or n in GOAL_FIELDS or n in COMMAND_FIELDS)
                and k in ("text", "episode_text")]

    def forward(self, obs: dict, state=None, done=None) -> EncoderOutput:
        B, T = obs[self.observation].shape[:2]
        summaries, cells = [], None
        for n in self.inputs:
            feats, summary, _ = encode_distinct(self.text[n], obs[n].flatten(0, 1))
            summaries.append(summary)
            if n == self.observation:
                cells = feats.transpose(1, 2)                             # [N, F, L]
        h = self.fuse(torch.cat(summaries, -1)).view(B, T, -1)
        h, state = self.recur(h, state, done)
        return EncoderOutput(h, state, cells.reshape(B, T, *cells.shape[1:]))
