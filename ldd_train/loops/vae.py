"""``ldd-train pretrain --objective vae``: the VAE baseline of the paper's comparison. The policy's
encoder learns to reconstruct each step's own observation (the prediction target's field, per cell)
through a KL-regularised latent (``models/vae.py``, ``objectives/vae.py``); the result is a teacher
file of the usual shape (``teacher.pt``: that encoder in a ``DynamicsModel``, ``extra["objective"] ==
"vae"``), so ``ldd-train rl --init RUN_DIR/teacher.pt`` (or ``--teacher RUN_DIR --method
ldd-no-distill``) starts the agent from it. Its next-step head is untrained: distilling from, or
shaping rewards with, a VAE teacher is not the VAE baseline.

Reads top to bottom as pretraining does and shares its setup (fields, held-out episodes, the run
directory, ``--resume``); held-out evaluation scores the reconstruction (from the latent's mean)
against each cell's most frequent symbol over ``--eval-batches`` training batches (the baseline).
Single process only (no torchrun).
"""
from __future__ import annotations

import logging
import time
from typing import Any

import torch

import ldd_data

from ..config import ConfigError, PretrainConfig, to_dict
from ..data import WindowStream
from ..models import save_teacher
from ..models.vae import VaeModel
from ..objectives.vae import count_symbols, most_frequent, vae_terms
from ..registry import resolve
from ..runs import RunDir
from .harness import (due, open_metrics, optimise, progress_bar, resume_from, save_checkpoint,
                      selection_summary, training_device, write_run_files)
from .pretrain import check_episodes, choose_fields, episode_sets, field_infos, stream_selection

log = logging.getLogger(__name__)

CHECKPOINT_VERSION = 1
METRIC_COLUMNS = ["loss", "recon", "kl", "cell_acc", "baseline_acc", "cells", "frames_per_s", "elapsed_s"]
TALLIES = ("loss", "recon", "kl", "right", "baseline_right", "cells", "n", "frames")


def _sums() -> dict[str, float]:
    return dict.fromkeys(TALLIES, 0.0)


def _add(acc: dict, terms: dict) -> None:
    for k in ("loss", "recon", "kl", "right", "baseline_right", "cells"):
        acc[k] += float(terms[k].detach())
    acc["n"] += 1


def _row(acc: dict) -> dict[str, float]:
    n, cells = max(acc["n"], 1), max(acc["cells"], 1.0)
    return {"loss": acc["loss"] / n, "recon": acc["recon"] / n, "kl": acc["kl"] / n,
            "cell_acc": acc["right"] / cells, "baseline_acc": acc["baseline_right"] / cells,
            "cells": acc["cells"]}


def pretrain_vae(cfg: PretrainConfig, run: RunDir, start: int | None, world: int = 1) -> dict[str, Any]:
    if world > 1:
        raise ConfigError("--objective vae runs in one process (not under torchrun)")
    device = training_device(cfg)
    source = resolve(cfg.dataset)
    ds = ldd_data.open(source)
    encoder, target, step_fields, episode_text = choose_fields(ds, cfg)
    train_sel, eval_sel = episode_sets(ds, cfg)
    check_episodes(ds, source, train_sel, eval_sel, cfg)

    def stream(sel: dict, **kw) -> WindowStream:
        return WindowStream(ds, batch_size=cfg.batch_size, seq_len=cfg.seq_len, fields=step_fields,
                            text_len=cfg.text_len, episode_text=episode_text,
                            episode_text_len=cfg.episode_text_len, **stream_selection(sel), **kw)

    train = stream(train_sel, mode=cfg.mode, seed=cfg.seed, prefetch=cfg.prefetch)
    infos = field_infos(train, episode_text)
    if infos[target].kind != "grid":
        raise ConfigError(f"--target {target}: the VAE reconstructs a grid of ids, not a "
                          f"{infos[target].kind}")
    torch.manual_seed(cfg.seed)
    try:
        model = VaeModel(encoder, infos, target, cfg.model_args, cfg.head_args).to(device)
    except (TypeError, ValueError, RuntimeError) as e:
        raise ConfigError(f"--model-args {cfg.model_args} / --head-args {cfg.head_args}: the {encoder} VAE "
                          f"cannot be built with them ({type(e).__name__}: {e})") from None
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    # the baseline: each cell's most frequent symbol over some training windows (their own stream)
    counts = None
    for b in stream(train_sel, mode="random", seed=cfg.seed + 2, num_batches=max(cfg.eval_batches, 1),
                    vocabs=train.vocabs, prefetch=0):
        counts = count_symbols(b[target], b["mask"], model.classes, counts)
    baseline = most_frequent(counts)
    step, acc = 0, _sums()
    if start is not None:
        step, acc = resume_from(run, start, "vae", "a VAE", CHECKPOINT_VERSION, model, opt, train)
    write_run_files(run, {
        "config": to_dict(cfg), "model": model.spec(), "objective": "vae",
        "dataset": {"source": source, "name": ds.name, "fields": step_fields, "episode_text": episode_text,
                    "train": selection_summary(train_sel), "eval": selection_summary(eval_sel)}},
        train_sel, eval_sel)
    metrics = open_metrics(run, METRIC_COLUMNS, start, resume=False)

    def evaluate() -> dict[str, float]:
        if not eval_sel["episodes"] or cfg.eval_batches <= 0:
            return {}
        model.eval()
        ev = _sums()
        with torch.no_grad():
            for b in stream(eval_sel, mode="random", seed=cfg.seed + 1, vocabs=train.vocabs,
                            num_batches=cfg.eval_batches, prefetch=0):
                b = {k: v.to(device) for k, v in b.items()}
                logits, mu, logvar = model({n: b[n] for n in model.inputs}, None, b["done"], sample=False)
                _add(ev, vae_terms(logits, b[target], b["mask"], mu, logvar, model.beta, baseline))
        model.train()
        return _row(ev)

    bar = progress_bar(cfg, step, "pretrain vae")
    it, t0 = iter(train), time.perf_counter()
    t_row = t0   # the sums hold one log interval's frames: their speed is over that interval
    last_eval: dict[str, float] = {}
    while step < cfg.steps:
        b = {k: v.to(device) for k, v in next(it).items()}
        logits, mu, logvar = model({n: b[n] for n in model.inputs}, None, b["done"])
        terms = vae_terms(logits, b[target], b["mask"], mu, logvar, model.beta_at(step, cfg.steps), baseline)
        optimise(opt, terms["loss"], model.parameters(), cfg.grad_clip)
        step += 1
        _add(acc, terms)
        acc["frames"] += float(b["mask"].sum())
        if due(step, cfg.log_every, cfg.steps):
            now = time.perf_counter()
            metrics.log(step, "train", {**_row(acc), "frames_per_s": acc["frames"] / max(now - t_row, 1e-9),
                                        "elapsed_s": now - t0})
            t_row = now
            acc = _sums()
        if due(step, cfg.eval_every, cfg.steps):
            last_eval = evaluate()
            if last_eval:
                metrics.log(step, "eval", last_eval)
        if due(step, cfg.checkpoint_every, cfg.steps):
            save_checkpoint(run, step, "vae", CHECKPOINT_VERSION, cfg, model, opt, train, acc)
        bar.update(1)
    bar.close()
    metrics.close()
    vocabs = {n: v.to_json() for n, v in train.vocabs.items()}
    save_teacher(model.teacher(), run.path / "teacher.pt", extra={
        "objective": "vae", "config": to_dict(cfg), "steps": step, "eval": last_eval, "dataset": source,
        "vocabs": vocabs, "vae": {"spec": model.spec(), "state_dict": model.state_dict()}})
    result = {"run": str(run.path), "objective": "vae", "steps": step, "eval": last_eval, "rank": 0}
    run.write_json("result.json", result)
    return result
