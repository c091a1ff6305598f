"""Next-observation prediction: cross-entropy per cell, and the accuracies worth watching.

A transition ``t -> t+1`` counts when both steps are real (``mask``) and step ``t`` does not end its
episode (``done``): the step after an episode's last is the next episode's first, not its future.

Most cells of a screen keep their id from one step to the next, so cell accuracy alone flatters any
model that copies: each score comes with what copying the last frame gets on the same cells, on the
cells that change (copying gets none of those right), and per screen region (a NetHack screen's map
rows, message row and status rows) when the model names its regions.
"""
from __future__ import annotations

import torch
from torch.nn import functional as F

# the tallies behind every accuracy: (name of the accuracy, its numerator, its denominator)
ACCURACIES = (("cell_acc", "right", "cells"), ("changed_acc", "changed_right", "changed"),
              ("kept_acc", "kept_right", "kept"), ("copy_acc", "copy_right", "cells"))
REGION_ACCURACIES = (("acc", "right", "cells"), ("copy_acc", "copy_right", "cells"),
                     ("changed_acc", "changed_right", "changed"), ("loss", "nll", "cells"))


def valid_transitions(mask: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
    """[B, T+1] step masks -> [B, T] transition mask."""
    return mask[:, :-1] & mask[:, 1:] & ~done[:, :-1]


def accuracies(tallies: dict[str, float], regions=()) -> dict[str, float]:
    """Accuracies from summed tallies (a batch's or many batches'): ``cell_acc``, ``changed_acc``
    (cells whose id changes), ``kept_acc`` (cells that keep it: where a model loses to copying),
    ``copy_acc``, and ``<region>_acc`` / ``<region>_copy_acc`` / ``<region>_changed_acc`` /
    ``<region>_loss`` (its mean cross-entropy: what a model learnt there before its arg-max moves) per
    region."""
    out = {name: tallies[num] / max(tallies[den], 1.0) for name, num, den in ACCURACIES}
    for r in regions:
        for name, num, den in REGION_ACCURACIES:
            if f"{r}_{num}" in tallies:   # (a checkpoint from before region losses has no nll)
                out[f"{r}_{name}"] = tallies[f"{r}_{num}"] / max(tallies[f"{r}_{den}"], 1.0)
    return out


def counted_cells(target: torch.Tensor, valid: torch.Tensor, ignore_index: int | None = None) -> torch.Tensor:
    """The cells scored: those of valid transitions (``valid [B, T]``) whose ``target`` id is not
    ``ignore_index``; ``[B, T, *cells]``."""
    counted = valid.reshape(valid.shape + (1,) * (target.dim() - 2)).expand_as(target)
    return counted & (target != ignore_index) if ignore_index is not None else counted


def dynamics_terms(logits: torch.Tensor | None, target: torch.Tensor, previous: torch.Tensor,
                   valid: torch.Tensor, ignore_index: int | None = None,
                   regions: dict[str, torch.Tensor] | None = None,
                   scored: tuple[torch.Tensor, torch.Tensor] | None = None,
                   counted: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """logits [B, T, *cells, K] (classes last); target, previous [B, T, *cells] (ids); valid [B, T];
    ``regions``: name -> boolean mask over ``*cells`` (e.g. the message row of a screen). Instead of
    logits, ``scored`` = (negative log-likelihood, arg-max id) per cell, as a decoder that scores
    without every cell's logits gives them (``GatedCellDecoder.scores``). ``counted``: the
    :func:`counted_cells` of ``target``, ``valid`` and ``ignore_index`` where the caller has them.

    Returns ``loss`` (mean cross-entropy over the counted cells, with gradient) and, detached: the
    accuracies of :func:`accuracies` and their tallies (``cells``, ``changed``, ``right``, ... and per
    region ``<region>_cells`` ...), so a caller can add batches up before dividing."""
    target = target.long()
    previous = previous.long()
    if counted is None:
        counted = counted_cells(target, valid, ignore_index)
    if scored is None:
        K = logits.shape[-1]
        ce = F.cross_entropy(logits.reshape(-1, K), target.reshape(-1).clamp(0, K - 1),
                             reduction="none").view_as(target)
    else:
        ce = scored[0]
    n = counted.sum()
    loss = (ce * counted).sum() / n.clamp(min=1)
    with torch.no_grad():
        right = ((logits.argmax(-1) if scored is None else scored[1]) == target) & counted
        same = (previous == target) & counted
        changed = counted & ~same
        masks = {"": (counted, right, same, changed)}
        for r, where in (regions or {}).items():
            w = where.to(counted.device)
            masks[f"{r}_"] = (counted & w, right & w, same & w, changed & w)
        terms: dict[str, torch.Tensor] = {"loss": loss}
        for p, (c, ri, sa, ch) in masks.items():
            terms.update({f"{p}cells": c.sum().float(), f"{p}right": ri.sum().float(),
                          f"{p}copy_right": sa.sum().float(), f"{p}changed": ch.sum().float(),
                          f"{p}changed_right": (ri & ch).sum().float(),
                          f"{p}nll": (ce.detach() * c).sum().float()})
        terms["kept"] = terms["copy_right"]
        terms["kept_right"] = (right & same).sum().float()
        terms.update({k: torch.tensor(v) for k, v in accuracies(
            {k: float(v) for k, v in terms.items() if k != "loss"}, regions or ()).items()})
    return terms
