"""Next-observation scores of a dynamics model: the terms of one batch, sums over batches (the tallies
of :func:`~ldd_train.objectives.dynamics_terms`, added before dividing), their summary, and the
held-out evaluation over a whole stream. The pretraining loop and ``ldd-train evaluate`` both score
with these, so their numbers mean the same."""
from __future__ import annotations

import torch
import torch.distributed as dist

from .data import WindowStream
from .models import DynamicsModel
from .objectives import dynamics_terms, valid_transitions
from .objectives.dynamics import accuracies, counted_cells

# the sums behind a summary besides the tallies: the loss weighted by cells, frames and seconds
BASE_SUMS = ("loss_sum", "cells", "right", "copy_right", "changed", "changed_right", "kept", "kept_right",
             "frames", "data_s", "total_s")
REGION_TALLIES = ("cells", "right", "copy_right", "changed", "changed_right", "nll")


def new_sums(regions=()) -> dict[str, float]:
    """Zeroed sums, with the tallies of each region in ``regions``."""
    return dict.fromkeys([*BASE_SUMS, *(f"{r}_{t}" for r in regions for t in REGION_TALLIES)], 0.0)


def sum_regions(acc: dict) -> list[str]:
    """The regions whose tallies ``acc`` holds, in order."""
    return [k[:-len("_cells")] for k in acc if k.endswith("_cells")]


def batch_terms(model, batch: dict, target: str, inputs: tuple[str, ...], loss_steps: int, ignore: int | None,
                device, regions: dict | None = None) -> dict[str, torch.Tensor]:
    """:func:`dynamics_terms` of one ``WindowStream`` batch (``[B, T+1]`` steps, ``T`` transitions):
    the model reads steps ``0..T-1`` and predicts ``target`` at ``1..T`` (only the last ``loss_steps``
    when > 0); ``ignore``: a target id not counted (text padding); ``regions``: name -> cell mask."""
    batch = {k: v.to(device, non_blocking=True) for k, v in batch.items()}
    obs = {k: batch[k][:, :-1] for k in inputs}
    valid = valid_transitions(batch["mask"], batch["done"])
    done = batch["done"][:, :-1]
    nxt, prev = batch[target][:, 1:], batch[target][:, :-1]
    if loss_steps:
        nxt, prev, valid = nxt[:, -loss_steps:], prev[:, -loss_steps:], valid[:, -loss_steps:]
    if model.training and getattr(getattr(model, "module", model), "scores_sparsely", False):
        # the gated decoder scores each cell without every cell's logits (same loss, faster)
        counted = counted_cells(nxt, valid, ignore)
        scored, _ = model(obs, None, done, last=loss_steps, target=nxt, counted=counted)
        return dynamics_terms(None, nxt, prev, valid, ignore_index=ignore, regions=regions, scored=scored,
                              counted=counted)
    logits, _ = model(obs, None, done, last=loss_steps)
    return dynamics_terms(logits, nxt, prev, valid, ignore_index=ignore, regions=regions)


def accumulate(acc: dict, terms: dict) -> None:
    """Add one batch's tallies to the sums ``acc`` (and its loss, weighted by the cells it counts)."""
    acc["loss_sum"] += float(terms["loss"].detach()) * float(terms["cells"])
    for k in acc:
        if k in terms and k != "loss_sum":
            acc[k] += float(terms[k])


def summarise(acc: dict) -> dict[str, float]:
    """The means of the sums: loss, the accuracies (cell, changed, kept, copy; per region), counts,
    and (when timed) frames per second and the share of time spent waiting for data."""
    regions = sum_regions(acc)
    out = {"loss": acc["loss_sum"] / max(acc["cells"], 1.0), **accuracies(acc, regions),
           "cells": acc["cells"], "changed": acc["changed"]}
    if acc["total_s"]:
        out["frames_per_s"] = acc["frames"] / acc["total_s"]
        out["data_wait_frac"] = acc["data_s"] / acc["total_s"]
    return out


def reduce_sums(acc: dict, world: int) -> dict:
    """The sums over all DDP processes (times averaged: they are wall time, not work)."""
    if world == 1:
        return dict(acc)
    keys = list(acc)
    t = torch.tensor([acc[k] for k in keys], dtype=torch.float64)
    dist.all_reduce(t)
    out = dict(zip(keys, t.tolist()))
    out["total_s"], out["data_s"] = out["total_s"] / world, out["data_s"] / world
    return out


@torch.no_grad()
def evaluate(model: DynamicsModel, stream: WindowStream | None, target: str, inputs: tuple[str, ...],
             loss_steps: int, ignore: int | None, device) -> dict[str, float]:
    """The summary over every batch of ``stream`` (the model in eval mode meanwhile); {} without one.
    Scored per region too where the model's encoder names regions of its target."""
    if stream is None:
        return {}
    regions = model.regions()
    model.eval()
    acc = new_sums(regions)
    for batch in stream:
        accumulate(acc, batch_terms(model, batch, target, inputs, loss_steps, ignore, device, regions))
    model.train()
    return summarise(acc)


def progress_fields(summary: dict, held_out: dict) -> dict[str, str]:
    """The progress bar's figures: training loss, cell accuracy (``acc``) beside copying the last
    frame (``copy``; an untrained model scores its prior: copying, for NetHack with a cleared
    message row), accuracy on the cells that change
    (``chg``; copying gets 0 there), map-row accuracy / copying on screens, and the same of the last
    held-out evaluation."""
    out = {"loss": f"{summary['loss']:.3f}", "acc": f"{summary['cell_acc']:.4f}",
           "copy": f"{summary['copy_acc']:.4f}", "chg": f"{summary['changed_acc']:.3f}"}
    if "map_acc" in summary:   # a screen: its map rows, model / copying
        out["map"] = f"{summary['map_acc']:.4f}/{summary['map_copy_acc']:.4f}"
    if held_out:
        out["eval"] = f"{held_out['cell_acc']:.4f}/{held_out['copy_acc']:.4f}"
        out["eval_chg"] = f"{held_out['changed_acc']:.3f}"
        if "map_acc" in held_out:
            out["eval_map"] = f"{held_out['map_acc']:.4f}/{held_out['map_copy_acc']:.4f}"
    return out


def select_teacher(select: str, step: int, last_eval: dict, best: dict) -> dict:
    """Which weights become ``teacher.pt``: the last step's, or (``best``) the step whose held-out cell
    accuracy was highest (the last when there was no evaluation). Returns its step, why, and its
    held-out scores."""
    if select == "best" and best and best["step"] != step and best["score"] > last_eval.get("cell_acc", -1):
        return {"step": best["step"], "select": "best", "eval": best["eval"]}
    return {"step": step, "select": select if last_eval or select == "last" else "last (no evaluation)",
            "eval": last_eval}
