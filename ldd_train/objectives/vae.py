"""The VAE objective (the negative ELBO per step: reconstruction cross-entropy summed over the cells of
the observation, plus ``beta`` x the KL divergence of the latent from N(0, I)), and the baseline it
must beat: each cell's most frequent symbol in the training data."""
from __future__ import annotations

import torch
from torch.nn import functional as F


def vae_terms(logits: torch.Tensor, target: torch.Tensor, valid: torch.Tensor, mu: torch.Tensor,
              logvar: torch.Tensor, beta: float = 1.0, baseline: torch.Tensor | None = None
              ) -> dict[str, torch.Tensor]:
    """logits ``[B, T, *cells, K]``, target ``[B, T, *cells]`` ids, valid ``[B, T]``, mu / logvar
    ``[B, T, Z]``; ``baseline``: ``[*cells]`` ids (the per-cell most-frequent symbol) scored on the
    same cells. Returns ``loss``, ``recon`` and ``kl`` (per step), and tallies ``right``,
    ``baseline_right``, ``cells``."""
    K = logits.shape[-1]
    v = valid.reshape(-1)
    steps = logits.reshape(v.numel(), -1, K)[v]                    # [N, cells, K]
    tgt = target.reshape(v.numel(), -1)[v].long().clamp(0, K - 1)  # [N, cells]
    if steps.shape[0] == 0:
        zero = logits.sum() * 0.0
        return {"loss": zero, "recon": zero.detach(), "kl": zero.detach(), "right": zero.detach(),
                "baseline_right": zero.detach(), "cells": zero.detach()}
    recon = F.cross_entropy(steps.transpose(1, 2), tgt, reduction="none").sum(1).mean()
    m, lv = mu.reshape(v.numel(), -1)[v], logvar.reshape(v.numel(), -1)[v]
    kl = (0.5 * (m.pow(2) + lv.exp() - 1.0 - lv)).sum(1).mean()
    out = {"loss": recon + beta * kl, "recon": recon.detach(), "kl": kl.detach(),
           "right": (steps.argmax(-1) == tgt).sum().detach().float(),
           "cells": torch.tensor(float(tgt.numel()))}
    out["baseline_right"] = ((baseline.reshape(1, -1).to(tgt.device) == tgt).sum().float()
                             if baseline is not None else torch.tensor(0.0))
    return out


def count_symbols(target: torch.Tensor, valid: torch.Tensor, classes: int,
                  counts: torch.Tensor | None = None) -> torch.Tensor:
    """Add the symbols of ``target [B, T, *cells]`` at the valid steps to ``counts [cells, classes]``."""
    v = valid.reshape(-1)
    tgt = target.reshape(v.numel(), -1)[v].long().clamp(0, classes - 1)
    if counts is None:
        counts = torch.zeros(tgt.shape[1], classes, dtype=torch.long)
    idx = tgt + torch.arange(tgt.shape[1]).unsqueeze(0) * classes
    counts += torch.bincount(idx.reshape(-1), minlength=counts.numel()).view_as(counts)
    return counts


def most_frequent(counts: torch.Tensor) -> torch.Tensor:
    """The per-cell most frequent symbol ``[cells]`` (ties: the smaller id)."""
    return counts.argmax(-1)
