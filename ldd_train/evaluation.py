"""Next-observation scores of a dynamics model: the terms of one batch, sums over batches (weighted
by the cells each counts), their summary, and the held-out evaluation over a whole stream. The
pretraining loop and ``ldd-train evaluate`` both score with these, so their numbers mean the same."""
from __future__ import annotations

import torch
import torch.distributed as dist

from .data import WindowStream
from .models import DynamicsModel
from .objectives import dynamics_terms, valid_transitions

# the running sums behind a summary: counts, count-weighted scores, frames and seconds
SUMS = ("loss_sum", "right", "changed_right", "copy_right", "cells", "changed", "frames", "data_s", "total_s")


def new_sums() -> dict[str, float]:
    return dict.fromkeys(SUMS, 0.0)


def batch_terms(model, batch: dict, target: str, inputs: tuple[str, ...], loss_steps: int, ignore: int | None,
                device) -> dict[str, torch.Tensor]:
    """:func:`dynamics_terms` of one ``WindowStream`` batch (``[B, T+1]`` steps, ``T`` transitions):
    the model reads steps ``0..T-1`` and predicts ``target`` at ``1..T`` (only the last ``loss_steps``
    when > 0); ``ignore``: a target id not counted (text padding)."""
    batch = {k: v.to(device, non_blocking=True) for k, v in batch.items()}
    obs = {k: batch[k][:, :-1] for k in inputs}
    valid = valid_transitions(batch["mask"], batch["done"])
    done = batch["done"][:, :-1]
    nxt, prev = batch[target][:, 1:], batch[target][:, :-1]
    if loss_steps:
        nxt, prev, valid = nxt[:, -loss_steps:], prev[:, -loss_steps:], valid[:, -loss_steps:]
    logits, _ = model(obs, None, done, last=loss_steps)
    return dynamics_terms(logits, nxt, prev, valid, ignore_index=ignore)


def accumulate(acc: dict, terms: dict) -> None:
    """Add one batch's terms to the sums ``acc`` (means weighted by the cells they count)."""
    n, c = float(terms["cells"]), float(terms["changed"])
    acc["loss_sum"] += float(terms["loss"].detach()) * n
    acc["right"] += float(terms["cell_acc"]) * n
    acc["changed_right"] += float(terms["changed_acc"]) * c
    acc["copy_right"] += float(terms["copy_acc"]) * n
    acc["cells"] += n
    acc["changed"] += c


def summarise(acc: dict) -> dict[str, float]:
    """The means of the sums: loss, cell / changed-cell / copy accuracy, counts, and (when timed)
    frames per second and the share of time spent waiting for data."""
    n, c = max(acc["cells"], 1.0), max(acc["changed"], 1.0)
    out = {"loss": acc["loss_sum"] / n, "cell_acc": acc["right"] / n, "changed_acc": acc["changed_right"] / c,
           "copy_acc": acc["copy_right"] / n, "cells": acc["cells"], "changed": acc["changed"]}
    if acc["total_s"]:
        out["frames_per_s"] = acc["frames"] / acc["total_s"]
        out["data_wait_frac"] = acc["data_s"] / acc["total_s"]
    return out


def reduce_sums(acc: dict, world: int) -> dict:
    """The sums over all DDP processes (times averaged: they are wall time, not work)."""
    if world == 1:
        return dict(acc)
    t = torch.tensor([acc[k] for k in SUMS], dtype=torch.float64)
    dist.all_reduce(t)
    out = dict(zip(SUMS, t.tolist()))
    out["total_s"], out["data_s"] = out["total_s"] / world, out["data_s"] / world
    return out


@torch.no_grad()
def evaluate(model: DynamicsModel, stream: WindowStream | None, target: str, inputs: tuple[str, ...],
             loss_steps: int, ignore: int | None, device) -> dict[str, float]:
    """The summary over every batch of ``stream`` (the model in eval mode meanwhile); {} without one."""
    if stream is None:
        return {}
    model.eval()
    acc = new_sums()
    for batch in stream:
        accumulate(acc, batch_terms(model, batch, target, inputs, loss_steps, ignore, device))
    model.train()
    return summarise(acc)
