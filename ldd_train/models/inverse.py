"""The inverse-dynamics model: two consecutive observations (and the episode's language) -> the
action taken between them.

``f_rep`` is an encoder of the registry run per frame (``recurrent=False`` where the encoder has the
setting, so a pair's prediction depends on that pair alone, in training, evaluation and labelling
alike). The head reads both frames' ``rep`` and, where the encoder has per-cell features, a small
convolution over the two frames' cells and their difference, max-pooled: what moved where is local
on the grid, so it needs no position-specific weights and works at any grid size.
"""
from __future__ import annotations

import inspect

import torch
from torch import nn

from .base import FieldInfo
from .encoders import build_encoder, encoder_class

INVERSE_VERSION = 1


def per_frame_settings(encoder: str, settings: dict | None) -> dict:
    """``settings`` with ``recurrent=False`` added where the encoder takes that setting."""
    out = dict(settings or {})
    if "recurrent" in inspect.signature(encoder_class(encoder).__init__).parameters:
        out.setdefault("recurrent", False)
    return out


class PairHead(nn.Module):
    """(rep_t, rep_t+1, cells_t, cells_t+1) -> action logits."""

    def __init__(self, rep_dim: int, cell_dim: int, grid_rank: int, n_actions: int, hidden: int = 128,
                 channels: int = 32):
        super().__init__()
        conv = {1: nn.Conv1d, 2: nn.Conv2d}.get(grid_rank) if cell_dim else None
        self.cells = None if conv is None else nn.Sequential(
            conv(3 * cell_dim, channels, 3, padding=1), nn.ReLU(), conv(channels, channels, 3, padding=1),
            nn.ReLU())
        width = 2 * rep_dim + (channels if self.cells is not None else 0)
        self.mlp = nn.Sequential(nn.Linear(width, hidden), nn.ReLU(), nn.Linear(hidden, n_actions))

    def forward(self, rep_a: torch.Tensor, rep_b: torch.Tensor, cells_a: torch.Tensor | None = None,
                cells_b: torch.Tensor | None = None) -> torch.Tensor:
        """rep [N, D], cells [N, F, *grid] -> logits [N, A]."""
        parts = [rep_a, rep_b]
        if self.cells is not None:
            x = self.cells(torch.cat([cells_a, cells_b, cells_b - cells_a], 1))
            parts.append(x.flatten(2).amax(-1))
        return self.mlp(torch.cat(parts, -1))


class InverseModel(nn.Module):
    """``InverseModel(encoder_name, fields, n_actions, settings, head)``; ``forward(obs [B, T, ...])``
    gives the logits of the action between each step and the next, ``[B, T - 1, A]``."""

    def __init__(self, encoder: str, fields: dict[str, FieldInfo], n_actions: int,
                 settings: dict | None = None, head: dict | None = None):
        super().__init__()
        if int(n_actions) < 1:
            raise ValueError(f"n_actions must be >= 1, not {n_actions!r}")
        self.encoder_name, self.fields = encoder, dict(fields)
        self.n_actions = int(n_actions)
        self.settings = per_frame_settings(encoder, settings)
        self.head_settings = dict(head or {})
        self.encoder = build_encoder(encoder, self.fields, **self.settings)
        if getattr(self.encoder, "core", None) is not None:
            raise ValueError("the inverse model reads frames one by one: give its encoder recurrent=false")
        self.head = PairHead(self.encoder.rep_dim, self.encoder.cell_dim, self._grid_rank(), self.n_actions,
                             **self.head_settings)

    def _grid_rank(self) -> int:
        """Spatial dimensions of the encoder's cells (probed once on a zero input; 0 when it has none)."""
        if not self.encoder.cell_dim:
            return 0
        with torch.no_grad():
            out = self.encoder(self.example(1, 1))
        return 0 if out.cells is None else out.cells.dim() - 3

    def example(self, B: int, T: int) -> dict[str, torch.Tensor]:
        """A zero input of the model's fields ``[B, T, ...]``."""
        out = {}
        for n in self.encoder.inputs:
            f = self.fields[n]
            dt = torch.int64 if f.kind in ("text", "episode_text") or f.dtype in ("uint16", "uint32") else \
                getattr(torch, f.dtype)
            out[n] = torch.zeros((B, T, *f.shape), dtype=dt)
        return out

    @property
    def inputs(self) -> tuple[str, ...]:
        return self.encoder.inputs

    def spec(self) -> dict:
        return {"version": INVERSE_VERSION, "kind": "inverse", "encoder": self.encoder_name,
                "settings": self.settings, "head": self.head_settings, "n_actions": self.n_actions,
                "fields": {n: f.to_dict() for n, f in self.fields.items()}}

    @classmethod
    def from_spec(cls, spec: dict) -> InverseModel:
        if spec.get("version") != INVERSE_VERSION or spec.get("kind") != "inverse":
            raise ValueError(f"not an inverse-model spec of version {INVERSE_VERSION}")
        fields = {n: FieldInfo.from_dict(d) for n, d in spec["fields"].items()}
        return cls(spec["encoder"], fields, spec["n_actions"], spec.get("settings"), spec.get("head"))

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        out = self.encoder({n: obs[n] for n in self.encoder.inputs})
        rep, cells = out.rep, out.cells
        B, T = rep.shape[:2]
        if T < 2:
            return rep.new_zeros(B, 0, self.n_actions)
        a, b = rep[:, :-1].flatten(0, 1), rep[:, 1:].flatten(0, 1)
        ca = cb = None
        if cells is not None and self.head.cells is not None:
            ca, cb = cells[:, :-1].flatten(0, 1), cells[:, 1:].flatten(0, 1)
        return self.head(a, b, ca, cb).view(B, T - 1, self.n_actions)

    def parameter_counts(self) -> dict[str, int]:
        def count(m: nn.Module) -> int:
            return sum(p.numel() for p in m.parameters())
        return {"encoder": count(self.encoder), "head": count(self.head), "total": count(self)}
