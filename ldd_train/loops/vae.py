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
import sys
import time
from typing import Any

import torch

import ldd_data

from .. import __version__
from ..config import ConfigError, InputError, PretrainConfig, to_dict
from ..data import WindowStream
from ..models import save_teacher
from ..models.vae import VaeModel
from ..objectives.vae import count_symbols, most_frequent, vae_terms
from ..registry import resolve
from ..runs import Metrics, RunDir, rng_state, set_rng_state
from .idm import device_of
from .pretrain import (check_episodes, choose_fields, episode_sets, field_infos, selection_summary,
                       stream_selection)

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
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    device = device_of(cfg.device)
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
        ck = run.load(start)
        if ck.get("version") != CHECKPOINT_VERSION or ck.get("kind") != "vae":
            raise InputError(f"{run.path}: checkpoint {start} is not a VAE checkpoint of version "
                             f"{CHECKPOINT_VERSION}")
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        try:
            train.load_state_dict(ck["stream"])
        except ValueError as e:
            raise InputError(f"{run.path}: checkpoint {start} was read from other data ({e})") from None
        set_rng_state(ck["rng"])
        step, acc = ck["step"], dict(ck["acc"])
    run.write_json("config.json", {
        "config": to_dict(cfg), "model": model.spec(), "objective": "vae",
        "dataset": {"source": source, "name": ds.name, "fields": step_fields, "episode_text": episode_text,
                    "train": selection_summary(train_sel), "eval": selection_summary(eval_sel)},
        "ldd_version": __version__, "torch": torch.__version__, "command": " ".join(sys.argv)})
    run.write_json("episodes.json", {
        "train": {**selection_summary(train_sel), "episode_ids": train_sel["episodes"]},
        "eval": {**selection_summary(eval_sel), "episode_ids": eval_sel["episodes"]}})
    metrics = Metrics(run, METRIC_COLUMNS, resume_step=start)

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

    bar = None
    if cfg.progress:
        from tqdm import tqdm
        bar = tqdm(total=cfg.steps, initial=step, desc="pretrain vae", unit="step", dynamic_ncols=True)
    it, t0 = iter(train), time.perf_counter()
    last_eval: dict[str, float] = {}
    while step < cfg.steps:
        b = {k: v.to(device) for k, v in next(it).items()}
        logits, mu, logvar = model({n: b[n] for n in model.inputs}, None, b["done"])
        terms = vae_terms(logits, b[target], b["mask"], mu, logvar, model.beta_at(step, cfg.steps), baseline)
        opt.zero_grad(set_to_none=True)
        terms["loss"].backward()
        if cfg.grad_clip:
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        opt.step()
        step += 1
        _add(acc, terms)
        acc["frames"] += float(b["mask"].sum())
        if step % cfg.log_every == 0 or step == cfg.steps:
            dt = time.perf_counter() - t0
            metrics.log(step, "train", {**_row(acc), "frames_per_s": acc["frames"] / max(dt, 1e-9),
                                        "elapsed_s": dt})
            acc = _sums()
        if (cfg.eval_every and step % cfg.eval_every == 0) or step == cfg.steps:
            last_eval = evaluate()
            if last_eval:
                metrics.log(step, "eval", last_eval)
        if (cfg.checkpoint_every and step % cfg.checkpoint_every == 0) or step == cfg.steps:
            run.save(step, {"version": CHECKPOINT_VERSION, "kind": "vae", "step": step, "spec": model.spec(),
                            "model": model.state_dict(), "optimizer": opt.state_dict(),
                            "stream": train.state_dict(), "rng": rng_state(), "acc": dict(acc),
                            "config": to_dict(cfg)}, keep=cfg.keep_checkpoints)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    metrics.close()
    vocabs = {n: v.to_json() for n, v in train.vocabs.items()}
    save_teacher(model.teacher(), run.path / "teacher.pt", extra={
        "objective": "vae", "config": to_dict(cfg), "steps": step, "eval": last_eval, "dataset": source,
        "vocabs": vocabs, "vae": {"spec": model.spec(), "state_dict": model.state_dict()}})
    result = {"run": str(run.path), "objective": "vae", "steps": step, "eval": last_eval, "rank": 0}
    run.write_json("result.json", result)
    return result
