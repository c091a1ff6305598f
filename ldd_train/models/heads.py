"""Heads that attach to an encoder's ``rep`` (and, for dynamics, its per-cell features).

The dynamics decoder predicts the next grid cell by cell: each cell's logits come from that cell's
own features, scaled and shifted by ``rep`` (FiLM), plus a coarse map decoded from ``rep`` and
upsampled, so ``rep`` can say *where* things change. Its size grows with the number of classes and
the coarse map, not with ``cells x classes`` as the upstream ``Linear(512, 24*80*256)`` head
(252M parameters) does.
"""
from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F


class CellDecoder(nn.Module):
    def __init__(self, rep_dim: int, cell_dim: int, grid: tuple[int, ...], depth: int, classes: int,
                 hidden: int = 64, coarse: int = 16, stride: int = 4, copy_prior: bool = True):
        super().__init__()
        self.grid, self.depth, self.classes = tuple(grid), depth, classes
        self.coarse_shape = tuple(math.ceil(s / stride) for s in self.grid)
        self.coarse = coarse
        self.from_rep = nn.Linear(rep_dim, coarse * math.prod(self.coarse_shape))
        self.film = nn.Linear(rep_dim, 2 * cell_dim) if cell_dim else None
        self.mlp = nn.Sequential(nn.Linear(cell_dim + coarse, hidden), nn.ReLU(),
                                 nn.Linear(hidden, depth * classes))
        # copy prior: a learned per-class bonus for "this cell keeps its current id" (most cells do).
        # Starting at log(K) + 2 makes an untrained decoder predict "no change" with p ~ 0.9, so
        # training starts from the copy-last-frame baseline and spends itself on what changes.
        self.copy_gain = nn.Parameter(torch.full((classes,), math.log(classes) + 2.0)) if copy_prior else None

    def features(self, rep: torch.Tensor, cells: torch.Tensor | None) -> torch.Tensor:
        """The input of ``mlp`` at each cell: [N, *grid, F + coarse]."""
        N = rep.shape[0]
        coarse = self.from_rep(rep).view(N, self.coarse, *self.coarse_shape)
        coarse = F.interpolate(coarse, size=self.grid, mode="nearest")
        parts = [coarse]
        if self.film is not None:
            gamma, beta = self.film(rep).chunk(2, -1)
            shape = (N, -1) + (1,) * len(self.grid)
            parts.insert(0, F.relu(cells * (1 + gamma.view(shape)) + beta.view(shape)))
        return torch.cat(parts, 1).movedim(1, -1)

    def forward(self, rep: torch.Tensor, cells: torch.Tensor | None,
                current: torch.Tensor | None = None) -> torch.Tensor:
        """rep [N, D], cells [N, F, *grid], current ids [N, *grid, depth] (-1 = unknown) ->
        logits [N, *grid, depth, classes] (classes last: no transposed copy of the largest tensor)."""
        N = rep.shape[0]
        logits = self.mlp(self.features(rep, cells)).view(N, *self.grid, self.depth, self.classes)
        if current is not None and self.copy_gain is not None:
            known = (current >= 0) & (current < self.classes)
            idx = current.clamp(0, self.classes - 1).long().unsqueeze(-1)
            bonus = (self.copy_gain[idx] * known.unsqueeze(-1)).to(logits.dtype)   # bfloat16 under autocast
            logits = logits.scatter_add_(-1, idx, bonus)  # in place: the logits are fresh, no copy
        return logits


class PolicyHead(nn.Module):
    def __init__(self, rep_dim: int, num_actions: int):
        super().__init__()
        self.fc = nn.Linear(rep_dim, num_actions)

    def forward(self, rep: torch.Tensor) -> torch.Tensor:
        return self.fc(rep)


class ValueHead(nn.Module):
    def __init__(self, rep_dim: int):
        super().__init__()
        self.fc = nn.Linear(rep_dim, 1)

    def forward(self, rep: torch.Tensor) -> torch.Tensor:
        return self.fc(rep).squeeze(-1)


class InverseDynamicsHead(nn.Module):
    """Two consecutive representations -> logits of the action between them."""

    def __init__(self, rep_dim: int, num_actions: int, hidden: int = 128):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(2 * rep_dim, hidden), nn.ReLU(), nn.Linear(hidden, num_actions))

    def forward(self, rep: torch.Tensor, next_rep: torch.Tensor) -> torch.Tensor:
        return self.mlp(torch.cat([rep, next_rep], -1))
