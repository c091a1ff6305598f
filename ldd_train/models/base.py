"""The one interface every encoder has, and the pieces encoders share.

An encoder reads a dict of ``[B, T, ...]`` tensors (the fields of a ``WindowStream`` batch) and a
recurrent state, and returns an :class:`EncoderOutput`: ``rep [B, T, D]`` (the representation
``f_rep`` that policy, value, inverse-dynamics heads and LDD distillation use), optionally ``cells``
``[B, T, F, *grid]`` (per-cell features a dynamics decoder refines, so it never has to squeeze a
whole screen through ``rep``), and the next state. ``done [B, T]`` (when given) resets the state after
the step it marks, so one window may hold the end of one episode and the start of the next.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

State = Any


@dataclass
class EncoderOutput:
    rep: torch.Tensor                    # [B, T, D]
    state: State                         # whatever initial_state returns; None for feed-forward encoders
    cells: torch.Tensor | None = None    # [B, T, F, *grid] per-cell features, when the encoder has a grid


@dataclass
class FieldInfo:
    """What a model needs to know about one input field (saved with the model, so a checkpoint
    can be rebuilt without the dataset)."""
    kind: str                            # grid | scalar | text | action | episode_text
    dtype: str
    shape: tuple[int, ...]
    vocab_size: int = 0                  # text: number of token ids (0 = pad, 1 = unknown)
    classes: int = 0                     # grid of ids: number of symbol classes
    tokens: tuple[str, ...] = ()         # the token of each id, where a model needs them (word grids)

    def to_dict(self) -> dict:
        d = {"kind": self.kind, "dtype": self.dtype, "shape": list(self.shape),
             "vocab_size": self.vocab_size, "classes": self.classes}
        return {**d, "tokens": list(self.tokens)} if self.tokens else d

    @classmethod
    def from_dict(cls, d: dict) -> FieldInfo:
        return cls(d["kind"], d["dtype"], tuple(d["shape"]), d.get("vocab_size", 0), d.get("classes", 0),
                   tuple(d.get("tokens", ())))


class Encoder(nn.Module):
    """Base class: subclasses set ``rep_dim`` and ``inputs`` (the field names they read), optionally
    a recurrent ``core`` (a :class:`Core`), and implement ``forward(obs, state=None, done=None) ->
    EncoderOutput``, passing their fused features through ``self.recur``."""

    rep_dim: int
    inputs: tuple[str, ...] = ()
    cell_dim: int = 0                    # F of ``cells``; 0 when the encoder has no per-cell features

    # no class-level ``core = None``: nn.Module keeps submodules in ``_modules``, which a class
    # attribute would shadow
    def initial_state(self, batch_size: int, device=None) -> State:
        core = getattr(self, "core", None)
        return core.initial_state(batch_size, device) if core is not None else None

    def recur(self, h: torch.Tensor, state: State, done: torch.Tensor | None):
        """Features [B, T, D] through the core (when there is one): (rep, next state)."""
        core = getattr(self, "core", None)
        return core(h, state, done) if core is not None else (h, state)

    def copy_source(self, obs: dict, target: str) -> torch.Tensor | None:
        """The current ids of the prediction target as this encoder sees them (-1 where hidden), for
        the dynamics decoder's copy prior; None when the target is not among the inputs."""
        return obs[target] if target in self.inputs else None


class Core(nn.Module):
    """LSTM over time that forgets its state after each ``done`` step."""

    def __init__(self, input_dim: int, hidden: int):
        super().__init__()
        self.hidden = hidden
        self.cell = nn.LSTMCell(input_dim, hidden)

    def initial_state(self, batch_size: int, device=None) -> tuple[torch.Tensor, torch.Tensor]:
        z = torch.zeros(batch_size, self.hidden, device=device)
        return z, z.clone()

    def forward(self, x: torch.Tensor, state, done: torch.Tensor | None = None):
        B, T = x.shape[:2]
        h, c = state if state is not None else self.initial_state(B, x.device)
        outs = []
        for t in range(T):
            h, c = self.cell(x[:, t], (h, c))
            outs.append(h)
            if done is not None:
                keep = (~done[:, t]).to(h.dtype).unsqueeze(1)
                h, c = h * keep, c * keep
        return torch.stack(outs, 1), (h, c)


class TextEncoder(nn.Module):
    """Token ids ``[N, L]`` -> per-token features ``[N, L, 2H]`` and a summary ``[N, 2H]`` (bi-GRU,
    mean over non-padding tokens). Padding id 0; an all-padding text gives zeros."""

    def __init__(self, vocab_size: int, emb: int, hidden: int):
        super().__init__()
        self.emb = nn.Embedding(max(vocab_size, 2), emb, padding_idx=0)
        self.rnn = nn.GRU(emb, hidden, batch_first=True, bidirectional=True)
        self.out_dim = 2 * hidden

    def forward(self, ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        mask = ids != 0
        feats, _ = self.rnn(self.emb(ids))
        feats = feats * mask.unsqueeze(-1)
        summary = feats.sum(1) / mask.sum(1, keepdim=True).clamp(min=1)
        return feats, summary, mask


def encode_distinct(enc: TextEncoder, ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Run ``enc`` once per distinct row of ``ids [..., L]`` (manuals and tasks repeat across a
    whole episode; messages repeat a lot) and scatter the results back to ``[..., L, *]``."""
    lead, L = ids.shape[:-1], ids.shape[-1]
    flat = ids.reshape(-1, L)
    uniq, inverse = torch.unique(flat, dim=0, return_inverse=True)
    feats, summary, mask = enc(uniq)
    return (feats[inverse].reshape(*lead, L, -1), summary[inverse].reshape(*lead, -1),
            mask[inverse].reshape(*lead, L))
