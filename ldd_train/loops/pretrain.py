"""Dynamics pretraining (phase 1 of LDD): learn to predict the next observation from action-free,
language-annotated demonstrations; the trained model is the teacher of the RL phase.

Reads top to bottom: resolve the dataset, split off held-out episodes, build the streams and the
model from the data's fields, then the loop (batch -> next-step cross-entropy -> Adam), with
metrics, held-out evaluation and checkpoints on the way, and the teacher file at the end. Runs as
one process or under ``torchrun`` (DDP; gloo on CPU). ``resume=True`` continues from
``checkpoints/last`` exactly: model, optimiser, RNG states, metric accumulators and data cursors.
"""
from __future__ import annotations

import logging
import os
import time
from typing import Any

import numpy as np
import torch
import torch.distributed as dist

import ldd_data
from ldd_data.format.schema import EPISODE_LANGUAGE

from ..config import ConfigError, InputError, PretrainConfig, to_dict
from ..data import WindowStream
from ..evaluation import (accumulate, batch_terms, evaluate, new_sums, progress_fields, reduce_sums,
                          select_teacher, summarise)
from ..models import ENCODERS, DynamicsModel, FieldInfo, default_encoder, save_teacher
from ..models.grid_text import add_word_tokens
from ..optimisation import lr_factor, make_optimizer, set_lr, warmup_steps
from ..registry import resolve
from ..runs import RunDir, rng_state, set_rng_state
from .harness import (open_metrics, optimise, progress_bar, resolve_run, selection_summary, training_device,
                      write_run_files)

log = logging.getLogger(__name__)

# 2: plain data only (RNG states as tensors and lists), vocabularies included; 3: tallies per screen
# region and the best held-out model so far
CHECKPOINT_VERSION = 3
# split names that are held out, best first (a dataset's dev split, then val*, eval*, test*): the
# environments write train/dev/test, Messenger val, ALFRED valid_seen/valid_unseen/tests_*
HELD_OUT_PREFIXES = ("dev", "val", "eval", "test")
# settings a resumed run may change; anything else must match the saved config
RESUMABLE_CHANGES = {"steps", "eval_every", "checkpoint_every", "log_every", "progress", "threads",
                     "prefetch", "device", "keep_checkpoints", "select"}
REGION_COLUMNS = [f"{r}_{a}" for r in ("map", "message", "status")
                  for a in ("acc", "copy_acc", "changed_acc", "loss")]
METRIC_COLUMNS = ["loss", "cell_acc", "changed_acc", "kept_acc", "copy_acc", *REGION_COLUMNS, "cells",
                  "changed", "lr", "frames_per_s", "data_wait_frac", "elapsed_s"]


# --------------------------------------------------------------------------- setup
def held_out_splits(names) -> list[str]:
    """The split names that mean held-out data, best first (dev, val*, eval*, test*, then by name)."""
    def rank(name: str) -> int | None:
        return next((i for i, p in enumerate(HELD_OUT_PREFIXES) if name.lower().startswith(p)), None)
    return sorted((n for n in names if rank(n) is not None), key=lambda n: (rank(n), n))


def episode_sets(ds, cfg: PretrainConfig) -> tuple[dict, dict]:
    """The training and held-out episodes: ``{"split": name | None, "episodes": sorted ids}`` each, plus
    ``"whole": True`` where the set is a whole split and ``"holdout"`` / ``"of"`` for a seeded
    ``--holdout`` fraction of the training split. Rule: train on ``--train-split``, else on ``train``
    when the dataset has it, else on every split whose name does not mean held-out; hold out
    ``--eval-split``, else the best held-out split other than the training one (dev before val*,
    eval*, test*), else a ``--holdout`` fraction of the training episodes. The two never overlap; a
    dataset whose every split is named held-out needs ``--train-split``."""
    ep = ds.episodes
    ids = ep["episode_id"].to_numpy()
    col = np.asarray(ep["split"].to_pylist(), dtype=object)
    names = list(dict.fromkeys(col.tolist()))
    for opt, want in (("--train-split", cfg.train_split), ("--eval-split", cfg.eval_split)):
        if want and want not in names:
            raise ConfigError(f"{opt} {want}: {ds.name} has no such split "
                              f"(its splits: {', '.join(names) or 'none'})")
    if cfg.train_split and cfg.train_split == cfg.eval_split:
        raise ConfigError(f"--train-split and --eval-split are both {cfg.train_split!r}: the held-out "
                          f"episodes would be trained on")
    held = held_out_splits(names)
    train_name = cfg.train_split or ("train" if "train" in names and cfg.eval_split != "train" else None)
    eval_name = cfg.eval_split or next((n for n in held if n != train_name), None)
    if train_name is not None:
        rows = col == train_name
    else:  # every split whose name does not mean held-out
        rows = ~np.isin(col, [*held, eval_name])
        if not rows.any() and len(names) > 1:
            raise ConfigError(f"{ds.name}: each of its splits ({', '.join(names)}) is named as held-out data "
                              f"and none is 'train': name the one to train on with --train-split")
        if not rows.any():  # one split, named like a held-out one: split it by --holdout
            if cfg.eval_split:
                raise ConfigError(f"--eval-split {cfg.eval_split}: it is every episode of {ds.name}, "
                                  f"none would be left to train on")
            rows, eval_name = np.ones(len(col), bool), None
        left = list(dict.fromkeys(col[rows].tolist()))
        train_name = left[0] if len(left) == 1 else None
    train_ids = np.sort(ids[rows])
    if eval_name is not None:
        return ({"split": train_name, "episodes": train_ids.tolist(), "whole": train_name is not None},
                {"split": eval_name, "episodes": np.sort(ids[col == eval_name]).tolist(), "whole": True})
    rng = np.random.default_rng([cfg.seed, 7])
    n = len(train_ids)
    n_eval = round(n * cfg.holdout) if n > 1 else 0
    n_eval = min(max(n_eval, 1 if cfg.holdout > 0 and n > 1 else 0), n - 1) if n else 0
    perm = rng.permutation(train_ids)
    return ({"split": train_name, "episodes": sorted(perm[n_eval:].tolist()), "whole": n_eval == 0 and
             train_name is not None},
            {"split": train_name, "episodes": sorted(perm[:n_eval].tolist()), "holdout": cfg.holdout,
             "of": train_name or "+".join(dict.fromkeys(col[rows].tolist()))})


def stream_selection(sel: dict) -> dict:
    """The WindowStream arguments of an episode set (a whole split by its name alone, so the stream's
    cursor reads as it did before episode lists were recorded)."""
    if sel.get("whole"):
        return {"split": sel["split"], "episodes": None}
    return {"split": None, "episodes": sel["episodes"]}


def check_episodes(ds, where: str, train_sel: dict, eval_sel: dict, cfg: PretrainConfig,
                   warn: bool = True) -> None:
    """Refuse a training set without a transition to learn; warn (``warn``: this process is the one
    that reports) about an empty held-out set and about windows longer than every episode."""
    ep = ds.episodes
    length = dict(zip(ep["episode_id"].to_numpy().tolist(), ep["length"].to_numpy().tolist()))
    train_len = [length[i] for i in train_sel["episodes"]]
    if not train_len:
        raise InputError(f"{where}: no training episodes ({selection_summary(train_sel)})")
    if max(train_len) < 2:
        raise InputError(f"{where}: no trainable transition: each of the {len(train_len)} training "
                         f"episodes has a single step (a transition needs two)")
    if not warn:
        return
    what = f"split {eval_sel['split']!r}" if "holdout" not in eval_sel else f"--holdout {cfg.holdout}"
    eval_len = [length[i] for i in eval_sel["episodes"]]
    if not eval_len:
        log.warning("%s: no held-out episodes (%s): the run reports no evaluation", where, what)
    elif max(eval_len) < 2:
        log.warning("%s: the held-out episodes (%s) have a single step each: nothing to evaluate",
                    where, what)
    for name, lens in (("training", train_len), ("held-out", eval_len)):
        if lens and max(lens) < cfg.seq_len + 1:
            log.warning("%s: windows of %d steps (--seq-len %d + 1) are longer than every %s episode "
                        "(the longest has %d): each window is one whole episode, padded", where,
                        cfg.seq_len + 1, cfg.seq_len, name, max(lens))


def available_fields(ds) -> dict[str, str]:
    """name -> kind of the step fields, plus the episode text fields that hold any text."""
    out = {f.name: f.kind for f in ds.fields}
    ep = ds.episodes
    for n in EPISODE_LANGUAGE:
        if n in ep.column_names and ep[n].null_count < ep.num_rows:
            out[n] = "episode_text"
    return out


def choose_fields(ds, cfg: PretrainConfig) -> tuple[str, str, list[str], list[str]]:
    """(encoder, target, step fields, episode text fields) the stream should read."""
    avail = available_fields(ds)
    drop = set(cfg.drop)
    unknown = drop - set(avail)
    if unknown:
        raise ConfigError(f"--drop: {ds.name}: cannot drop {sorted(unknown)}: no such fields "
                          f"(fields: {sorted(avail)})")
    encoder = cfg.model or default_encoder(avail)
    if encoder not in ENCODERS:
        raise ConfigError(f"--model: unknown model {encoder!r}; known: {sorted(ENCODERS)}")
    target = cfg.target or ("tty_chars" if "tty_chars" in avail else
                            next((n for n, k in avail.items() if k == "grid"), "observation"))
    if target not in avail:
        raise ConfigError(f"--target: {ds.name}: no target field {target!r} (fields: {sorted(avail)})")
    if target in drop:
        raise ConfigError(f"--drop {target}: the prediction target cannot be dropped")
    wanted = [n for n in ENCODERS[encoder].wants(avail) if n not in drop]
    if target not in wanted:
        wanted.insert(0, target)
    step = [n for n in wanted if avail[n] != "episode_text"]
    episode = [n for n in wanted if avail[n] == "episode_text"]
    return encoder, target, step, episode


def grid_classes(ds, name: str, dtype: str) -> int:
    if name == "tty_chars":
        return 256
    st = (ds.manifest.get("stats") or {}).get("steps", {}).get(name) or {}
    if st.get("max") is not None:
        return int(st["max"]) + 1
    return 256 if dtype == "uint8" else 1 << 16


def field_infos(stream: WindowStream, episode_text: list[str]) -> dict[str, FieldInfo]:
    infos = {}
    for n in stream.fields:
        spec = stream.specs[n]
        if n in stream.text_fields:
            infos[n] = FieldInfo("text", "int64", (stream.text_len,), vocab_size=len(stream.vocabs[n]))
        elif spec.kind == "grid" and np.issubdtype(spec.np_dtype, np.integer):
            infos[n] = FieldInfo("grid", spec.dtype, tuple(spec.shape),
                                 classes=grid_classes(stream.ds, n, spec.dtype))
        else:
            infos[n] = FieldInfo(spec.kind, spec.dtype, tuple(spec.shape))
    for n in episode_text:
        infos[n] = FieldInfo("episode_text", "int64", (stream.episode_text_len,),
                             vocab_size=len(stream.vocabs[n]))
    return add_word_tokens(infos, stream.vocabs, stream.specs)  # a word grid shares the text's words


def distributed() -> tuple[int, int]:
    """(rank, world size), starting the process group when launched by torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("gloo" if not torch.cuda.is_available() else "nccl")
    return (dist.get_rank(), dist.get_world_size()) if world > 1 else (0, 1)


# --------------------------------------------------------------------------- the loop
def pretrain(cfg: PretrainConfig, resume: bool = False, changed: set[str] | None = None) -> dict[str, Any]:
    rank, world = distributed()
    cfg, run, start = resolve_run(PretrainConfig, cfg, set(changed or ()), resume, "pretrain",
                                  RESUMABLE_CHANGES)
    if cfg.objective == "vae":  # the VAE baseline: its own loop, the same run directory and teacher file
        from .vae import pretrain_vae
        return pretrain_vae(cfg, run, start, world)
    device = training_device(cfg)
    if cfg.batch_size % world:
        raise ConfigError(f"--batch-size {cfg.batch_size} does not divide over {world} processes")
    source = resolve(cfg.dataset)
    ds = ldd_data.open(source)
    encoder, target, step_fields, episode_text = choose_fields(ds, cfg)
    train_sel, eval_sel = episode_sets(ds, cfg)
    check_episodes(ds, source, train_sel, eval_sel, cfg, warn=rank == 0)
    if rank == 0:
        log.info("training on %s; held out: %s", selection_summary(train_sel), selection_summary(eval_sel))

    def stream(sel: dict, **kw) -> WindowStream:
        s = WindowStream(ds, batch_size=kw.pop("batch_size", cfg.batch_size // world),
                         seq_len=cfg.seq_len + 1, fields=step_fields, text_len=cfg.text_len,
                         episode_text=episode_text, episode_text_len=cfg.episode_text_len,
                         **stream_selection(sel), **kw)
        return s

    train = stream(train_sel, mode=cfg.mode, seed=cfg.seed, rank=rank, world_size=world,
                   prefetch=cfg.prefetch)

    def eval_stream() -> WindowStream | None:
        if eval_sel.get("episodes") == [] or cfg.eval_batches <= 0:
            return None
        s = stream(eval_sel, batch_size=cfg.batch_size, mode="random", seed=cfg.seed + 1, vocabs=train.vocabs,
                   num_batches=cfg.eval_batches, prefetch=0)
        return s if s.num_episodes else None

    torch.manual_seed(cfg.seed)
    infos = field_infos(train, episode_text)
    try:
        settings = {**({"size": cfg.model_size} if cfg.model_size else {}), **cfg.model_args}
        model = DynamicsModel(encoder, infos, target, settings, cfg.head_args).to(device)
    except (TypeError, ValueError, RuntimeError) as e:  # a setting the encoder or decoder cannot take
        why = f"{type(e).__name__}: {str(e).splitlines()[0][:160]}" if str(e) else type(e).__name__
        raise ConfigError(f"--model-args {cfg.model_args} / --head-args {cfg.head_args}: the {encoder} "
                          f"model cannot be built with them ({why})") from None
    ignore = 0 if infos[target].kind in ("text", "episode_text") else None
    inputs = model.inputs
    regions = model.regions()
    opt = make_optimizer(model, cfg.lr, cfg.weight_decay)
    net = torch.nn.parallel.DistributedDataParallel(model) if world > 1 else model

    step, acc = 0, new_sums(regions)
    best: dict = {}   # the best held-out evaluation so far: step, score, eval, model weights
    if start is not None:
        ck = run.load(start)
        if ck.get("version") != CHECKPOINT_VERSION:
            raise InputError(f"{run.path}: checkpoint {start} has format {ck.get('version')}, this ldd reads "
                             f"format {CHECKPOINT_VERSION}")
        if len(ck["streams"]) != world:
            raise ConfigError(f"{run.path}: checkpoint {start} was written by {len(ck['streams'])} "
                              f"processes; resume it with the same number (this run has {world})")
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        try:
            train.load_state_dict(ck["streams"][rank])
        except ValueError as e:  # another dataset, or episodes chosen by another rule
            raise InputError(f"{run.path}: checkpoint {start} was read from other data than this run "
                             f"selects ({e})") from None
        set_rng_state(ck["rng"][rank])
        step, acc, best = ck["step"], dict(ck["acc"][rank]), dict(ck.get("best") or {})
    if rank == 0:
        write_run_files(run, {
            "config": to_dict(cfg), "model": model.spec(), "parameters": model.parameter_counts(),
            "dataset": {"source": source, "name": ds.name, "fields": step_fields,
                        "episode_text": episode_text,
                        "train": selection_summary(train_sel), "eval": selection_summary(eval_sel)},
            "world_size": world}, train_sel, eval_sel)
        # a run from before the region losses keeps its file's columns
        metrics = open_metrics(run, METRIC_COLUMNS, start, resume, fewer_ok=True)
    if start is not None and rank == 0:
        log.info("resuming %s from step %d", run.path, start)

    bar = progress_bar(cfg, step, "pretrain") if rank == 0 else None
    last_eval: dict[str, float] = {}
    if rank == 0 and step == 0 and cfg.eval_every:
        # the untrained model: what the decoder's prior alone scores (copying the last frame, and for
        # NetHack a cleared message row); never a teacher candidate
        prior = evaluate(model, eval_stream(), target, inputs, cfg.loss_steps, ignore, device)
        if prior:
            metrics.log(0, "eval", prior)
    it = iter(train)
    t_start, timed = time.perf_counter(), {"frames": 0.0, "s": 0.0}   # this session's training speed
    while step < cfg.steps:
        t0 = time.perf_counter()
        try:
            batch = next(it)
        except StopIteration:  # a finite stream (epochs set) ran out
            break
        t1 = time.perf_counter()
        set_lr(opt, cfg.lr * lr_factor(step, cfg.steps, cfg.schedule, warmup_steps(cfg.warmup, cfg.steps),
                                       cfg.lr_final))
        terms = batch_terms(net, batch, target, inputs, cfg.loss_steps, ignore, device, regions)
        optimise(opt, terms["loss"], model.parameters(), cfg.grad_clip)
        step += 1
        accumulate(acc, terms)
        acc["frames"] += float(batch["mask"][:, 1:].sum())
        acc["data_s"] += t1 - t0
        acc["total_s"] += time.perf_counter() - t0
        timed["frames"] += float(batch["mask"][:, 1:].sum())
        timed["s"] += time.perf_counter() - t0
        if step % cfg.log_every == 0 or step == cfg.steps:
            summary = summarise(reduce_sums(acc, world))
            acc = new_sums(regions)
            if rank == 0:
                metrics.log(step, "train", {**summary, "lr": opt.param_groups[0]["lr"],
                                            "elapsed_s": time.perf_counter() - t_start})
                if bar is not None:
                    bar.set_postfix(progress_fields(summary, last_eval), refresh=False)
        if rank == 0 and ((cfg.eval_every and step % cfg.eval_every == 0) or step == cfg.steps):
            last_eval = evaluate(model, eval_stream(), target, inputs, cfg.loss_steps, ignore, device)
            if last_eval:
                metrics.log(step, "eval", last_eval)
                if not best or last_eval["cell_acc"] >= best["score"]:   # ties: the later step
                    best = {"step": step, "score": last_eval["cell_acc"], "eval": last_eval,
                            "model": {k: v.detach().clone() for k, v in model.state_dict().items()}}
        if (cfg.checkpoint_every and step % cfg.checkpoint_every == 0) or step == cfg.steps:
            save_checkpoint(run, cfg, model, opt, train, acc, step, rank, world, best)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    chosen = select_teacher(cfg.select, step, last_eval, best)
    result = {"run": str(run.path), "steps": step, "eval": last_eval, "teacher": chosen,
              "frames_per_s": timed["frames"] / max(timed["s"], 1e-9), "parameters": model.parameter_counts(),
              "rank": rank}
    if rank == 0:
        if chosen["step"] != step:
            model.load_state_dict(best["model"])
        save_teacher(model, run.path / "teacher.pt", extra={
            "config": to_dict(cfg), "steps": step, "teacher": chosen, "eval": chosen["eval"],
            "dataset": source,
            # the model's token ids mean these words: data it reads later is tokenised with them
            "vocabs": {n: v.to_json() for n, v in train.vocabs.items()}})
        metrics.close()
        saved = run.read_json("config.json")
        run.write_json("config.json", {**saved, "teacher": {k: v for k, v in chosen.items() if k != "eval"}})
        run.write_json("result.json", result)
    if world > 1:
        dist.barrier()
    return result


def save_checkpoint(run: RunDir, cfg, model, opt, train: WindowStream, acc: dict, step: int, rank: int,
                    world: int, best: dict) -> None:
    mine = {"stream": train.state_dict(), "rng": rng_state(), "acc": dict(acc)}
    if world > 1:
        every: list = [None] * world
        dist.all_gather_object(every, mine)
    else:
        every = [mine]
    if rank == 0:
        run.save(step, {"version": CHECKPOINT_VERSION, "step": step, "spec": model.spec(),
                        "model": model.state_dict(), "optimizer": opt.state_dict(),
                        "streams": [e["stream"] for e in every], "rng": [e["rng"] for e in every],
                        "acc": [e["acc"] for e in every], "config": to_dict(cfg), "best": best,
                        # `evaluate --model CHECKPOINT` reads the data with the run's vocabularies
                        "vocabs": {n: v.to_json() for n, v in train.vocabs.items()}},
                 keep=cfg.keep_checkpoints)
    if world > 1:
        dist.barrier()
