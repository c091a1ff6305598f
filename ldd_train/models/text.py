"""Text-only encoder (ALFWorld / TextWorld): the observation, the goal and the commands on offer
are encoded by their own bi-GRUs; the summaries are fused and fed to an optional recurrent core.
The observation's per-token features are the "cells" a dynamics decoder turns into the next
observation's tokens, one position per cell.

Command scoring (``command_scorer=True``): the admissible commands may arrive one per row,
``[B, T, K, Lc]`` token ids (row ``k`` the command of action slot ``k``, all-zero rows for empty slots).
Each command is then encoded on its own by the commands' bi-GRU and :meth:`TextOnlyEncoder.score_commands`
gives action logits ``[B, T, K]``: the dot product of a query made from ``rep`` with each command's
summary, scaled by ``1 / sqrt(F)``. A command scores the same in every slot, so the policy follows
the words of a command, not its position in the list; the RL agent takes these scores as its policy
logits (``ldd_train.models.agent``). ``command_rows="admissible_rows"``: the rows come under that key
while the field itself stays one text (read as a dataset-trained teacher reads it, so a teacher's
encoder weights fit unchanged), and only ``score_commands`` reads the rows. Rows in the field itself
are context too: their summaries averaged over the non-empty slots. With the commands as one flat
text ``[B, T, L]`` (how a dataset's JSON ``admissible`` is tokenised) the encoder reads them as
context only."""
from __future__ import annotations

import math

import torch
from torch import nn

from .base import Core, Encoder, EncoderOutput, FieldInfo, TextEncoder, encode_distinct

GOAL_FIELDS = ("goal", "task", "instruction")
COMMAND_FIELDS = ("admissible",)


class TextOnlyEncoder(Encoder):
    name = "text"
    command_fields = COMMAND_FIELDS   # the fields score_commands scores (rl.observations lays out their rows)

    def __init__(self, fields: dict[str, FieldInfo], observation: str = "observation", emb: int = 32,
                 text_hidden: int = 64, hidden: int = 128, recurrent: bool = True,
                 command_scorer: bool = False, command_rows: str = ""):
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
        if command_scorer and not self.commands:
            raise ValueError(f"command_scorer needs a commands field {COMMAND_FIELDS}; text fields: {texts}")
        # opt-in, so encoders saved before it load unchanged (their state dicts lack the query)
        self.command_query = nn.Linear(hidden, 2 * text_hidden) if command_scorer else None
        # where the scored rows are when the commands field itself is one text (a teacher's layout): the
        # observation key of its [K, Lc] rows, which the agent passes to score_commands; "" = the field
        self.command_rows = command_rows

    @staticmethod
    def wants(available: dict[str, str]) -> list[str]:
        return [n for n, k in available.items()
                if (n == "observation" or n in GOAL_FIELDS or n in COMMAND_FIELDS)
                and k in ("text", "episode_text")]

    def forward(self, obs: dict, state=None, done=None) -> EncoderOutput:
        B, T = obs[self.observation].shape[:2]
        summaries, cells = [], None
        for n in self.inputs:
            if n in self.commands and obs[n].dim() == 4:   # one command a row: their mean is the context
                present = (obs[n] != 0).any(-1, keepdim=True).to(torch.float32)       # [B, T, K, 1]
                mean = (self._command_summaries(n, obs[n]) * present).sum(2) / present.sum(2).clamp(min=1)
                summaries.append(mean.flatten(0, 1))
                continue
            feats, summary, _ = encode_distinct(self.text[n], obs[n].flatten(0, 1))
            summaries.append(summary)
            if n == self.observation:
                cells = feats.transpose(1, 2)                             # [N, F, L]
        h = self.fuse(torch.cat(summaries, -1)).view(B, T, -1)
        h, state = self.recur(h, state, done)
        return EncoderOutput(h, state, cells.reshape(B, T, *cells.shape[1:]))

    def _command_summaries(self, name: str, ids: torch.Tensor) -> torch.Tensor:
        """[B, T, K, Lc] command ids -> [B, T, K, F] summaries (zeros for empty slots)."""
        return encode_distinct(self.text[name], ids)[1]

    def score_commands(self, rep: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        """Action logits ``[B, T, K]`` from ``rep [B, T, D]`` and the commands ``[B, T, K, Lc]`` (needs
        ``command_scorer=True``); masking the empty slots is the caller's (the environment's action_mask)."""
        if self.command_query is None:
            raise ValueError("this text encoder was built without command_scorer=True")
        if commands.dim() != 4:
            raise ValueError(f"commands must be [B, T, K, Lc] token ids, one command a row; got "
                             f"{tuple(commands.shape)}")
        keys = self._command_summaries(self.commands[0], commands)              # [B, T, K, F]
        query = self.command_query(rep)                                        # [B, T, F]
        # a matmul, not einsum: aten::einsum has an argument named "path", which the policy loader refuses
        return (keys @ query.unsqueeze(-1)).squeeze(-1) / math.sqrt(keys.shape[-1])
