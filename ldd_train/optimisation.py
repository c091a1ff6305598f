"""The optimiser of a training run and its learning-rate schedule.

Weight decay applies to the weight matrices and kernels only: biases, embeddings and learned
per-class gains (the dynamics decoder's copy prior) keep their values, so decay never pulls a model
away from "this cell keeps its id". The schedule is a linear warm-up to the base rate, then a cosine
or linear decay to ``final`` times it at the last step (as the upstream dynamics code decayed it
linearly), or a constant rate.
"""
from __future__ import annotations

import math

import torch
from torch import nn

SCHEDULES = ("cosine", "linear", "constant")


def parameter_groups(model: nn.Module, weight_decay: float) -> list[dict]:
    """AdamW groups: decayed weights (>= 2 dims, not an embedding table) and the rest undecayed."""
    decayed, kept, seen = [], [], set()
    for module in model.modules():
        for name, p in module.named_parameters(recurse=False):
            if id(p) in seen or not p.requires_grad:
                continue
            seen.add(id(p))
            (decayed if p.dim() >= 2 and not isinstance(module, nn.Embedding) and "emb" not in name
             else kept).append(p)
    return [{"params": decayed, "weight_decay": weight_decay}, {"params": kept, "weight_decay": 0.0}]


def make_optimizer(model: nn.Module, lr: float, weight_decay: float) -> torch.optim.Optimizer:
    return torch.optim.AdamW(parameter_groups(model, weight_decay), lr=lr)


def lr_factor(step: int, total: int, schedule: str = "cosine", warmup: int = 0, final: float = 0.1) -> float:
    """The multiple of the base rate for optimiser step ``step`` (0-based) of ``total``."""
    if warmup and step < warmup:
        return (step + 1) / warmup
    if schedule == "constant" or total <= warmup + 1:
        return 1.0
    done = min(max((step - warmup) / (total - warmup - 1), 0.0), 1.0)
    if schedule == "linear":
        return 1.0 - (1.0 - final) * done
    if schedule == "cosine":
        return final + (1.0 - final) * 0.5 * (1.0 + math.cos(math.pi * done))
    raise ValueError(f"unknown schedule {schedule!r}; known: {', '.join(SCHEDULES)}")


def warmup_steps(warmup: float, total: int) -> int:
    """Warm-up steps of a run of ``total`` steps: ``warmup`` < 1 is a fraction of them, else a count."""
    return round(warmup * total) if warmup < 1 else int(warmup)


def set_lr(opt: torch.optim.Optimizer, lr: float) -> None:
    for g in opt.param_groups:
        g["lr"] = lr
