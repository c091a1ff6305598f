"""Next-observation prediction: cross-entropy per cell, and the accuracies worth watching.

A transition ``t -> t+1`` counts when both steps are real (``mask``) and step ``t`` does not end its
episode (``done``): the step after an episode's last is the next episode's first, not its future.
"""
from __future__ import annotations

import torch
from torch.nn import functional as F


def valid_transitions(mask: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
    """[B, T+1] step masks -> [B, T] transition mask."""
    return mask[:, :-1] & mask[:, 1:] & ~done[:, :-1]


def dynamics_terms(logits: torch.Tensor, target: torch.Tensor, previous: torch.Tensor, valid: torch.Tensor,
                   ignore_index: int | None = None) -> dict[str, torch.Tensor]:
    """logits [B, T, *cells, K] (classes last); target, previous [B, T, *cells] (ids); valid [B, T].

    Returns ``loss`` (mean cross-entropy over the counted cells, with gradient) and, detached:
    ``cell_acc``, ``changed_acc`` (accuracy on cells whose id changes), ``copy_acc`` (what copying
    the last frame scores on the same cells), and the counts ``cells`` / ``changed`` (so a caller can
    weight means across batches)."""
    K = logits.shape[-1]
    target = target.long()
    previous = previous.long()
    counted = valid.reshape(valid.shape + (1,) * (target.dim() - 2)).expand_as(target)
    if ignore_index is not None:
        counted = counted & (target != ignore_index)
    flat_logits = logits.reshape(-1, K)
    ce = F.cross_entropy(flat_logits, target.reshape(-1).clamp(0, K - 1), reduction="none").view_as(target)
    n = counted.sum()
    loss = (ce * counted).sum() / n.clamp(min=1)
    with torch.no_grad():
        pred = logits.argmax(-1)
        right = (pred == target) & counted
        changed = (previous != target) & counted
        nf, cf = n.clamp(min=1).float(), changed.sum().clamp(min=1).float()
        terms = {"loss": loss, "cell_acc": right.sum() / nf, "changed_acc": (right & changed).sum() / cf,
                 "copy_acc": ((previous == target) & counted).sum() / nf,
                 "cells": n.float(), "changed": changed.sum().float()}
    return terms
