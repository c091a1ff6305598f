"""Action cross-entropy: the inverse-dynamics model's objective (the action between two frames) and
behavioural cloning's (the action taken at a frame), with the tallies their accuracies need.

An action counts where it is known: ``action >= 0`` (the stream reads a null action as -1: steps
whose ``action_source`` is ``none``, an episode's last step among them) and the step is real.
"""
from __future__ import annotations

import torch
from torch.nn import functional as F


def pair_targets(batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """A ``[B, T]`` batch -> the action between each step and the next ``[B, T - 1]`` and where it
    counts: both steps real, the same episode, the first not its episode's last, the action known."""
    action = batch["action"][:, :-1].long()
    valid = (batch["mask"][:, :-1] & batch["mask"][:, 1:] & ~batch["done"][:, :-1]
             & (batch["episode_id"][:, :-1] == batch["episode_id"][:, 1:]) & (action >= 0))
    return action, valid


def step_targets(batch: dict[str, torch.Tensor], min_confidence: float = 0.0
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """A ``[B, T]`` batch -> the action of each step and where it counts (real, known, and where the
    batch has ``action_confidence``, at least ``min_confidence``)."""
    action = batch["action"].long()
    valid = batch["mask"] & (action >= 0)
    if min_confidence > 0 and "action_confidence" in batch:
        valid &= torch.nan_to_num(batch["action_confidence"], nan=0.0) >= min_confidence
    return action, valid


def action_terms(logits: torch.Tensor, action: torch.Tensor, valid: torch.Tensor,
                 weight: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """logits ``[..., A]``, action and valid ``[...]`` -> ``loss`` (mean cross-entropy over the valid
    actions, weighted by ``weight`` where given), ``right`` and ``count`` (tallies, no gradient)."""
    flat, a, v = logits.reshape(-1, logits.shape[-1]), action.reshape(-1), valid.reshape(-1)
    if not bool(v.any()):
        zero = logits.sum() * 0.0
        return {"loss": zero, "right": zero.detach(), "count": zero.detach()}
    ce = F.cross_entropy(flat[v], a[v], reduction="none")
    if weight is not None:
        w = weight.reshape(-1)[v]
        loss = (ce * w).sum() / w.sum().clamp(min=1e-8)
    else:
        loss = ce.mean()
    right = (flat[v].argmax(-1) == a[v]).sum().detach().float()
    return {"loss": loss, "right": right, "count": v.sum().detach().float()}


def confusion(predicted: torch.Tensor, action: torch.Tensor, n_actions: int) -> torch.Tensor:
    """``[A, A]`` counts: row the true action, column the predicted one."""
    idx = action.long() * n_actions + predicted.long()
    return torch.bincount(idx, minlength=n_actions * n_actions).view(n_actions, n_actions)


def confusion_summary(conf: torch.Tensor, majority: int | None = None,
                      names: list[str] | None = None) -> dict:
    """Accuracy, per-class recall and counts from a confusion matrix; ``majority``: the action a
    majority baseline always predicts (its accuracy on the same steps comes with it)."""
    conf = conf.double()
    total = float(conf.sum())
    per_class = {}
    for i in range(conf.shape[0]):
        n = float(conf[i].sum())
        if n:
            key = names[i] if names and i < len(names) else str(i)
            per_class[key] = {"count": int(n), "recall": float(conf[i, i]) / n,
                              "precision": float(conf[i, i]) / max(float(conf[:, i].sum()), 1.0)}
    out = {"count": int(total), "accuracy": float(conf.diag().sum()) / total if total else 0.0,
           "per_class": per_class}
    if majority is not None:
        out["majority_action"] = int(majority)
        known = total and majority < len(conf)
        out["majority_accuracy"] = float(conf[majority].sum()) / total if known else 0.0
    return out
