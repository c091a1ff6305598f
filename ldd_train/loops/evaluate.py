"""Dynamics accuracy of a trained model (a teacher file) on any dataset with the same fields, e.g.
held-out expert demonstrations for a model trained on random-policy rollouts."""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import torch

import ldd_data

from ..config import ConfigError, InputError
from ..data import Vocab, WindowStream
from ..evaluation import evaluate
from ..models import load_teacher
from ..registry import resolve

log = logging.getLogger(__name__)


def evaluate_teacher(model_path: str, dataset: str, batches: int = 16, batch_size: int = 16,
                     seq_len: int | None = None,
                     loss_steps: int | None = None, split: str | None = None, seed: int = 1,
                     device: str = "cpu") -> dict[str, Any]:
    path = Path(model_path)
    if path.is_dir() and not (path / "state.pt").exists():
        hint = f"; its teacher is {path / 'teacher.pt'}" if (path / "teacher.pt").is_file() else ""
        raise InputError(f"{path}: a directory, not a pretraining checkpoint (no state.pt){hint}: give a "
                         f"teacher file (RUN_DIR/teacher.pt) or a checkpoint directory "
                         f"(RUN_DIR/checkpoints/<step>)")
    model, extra = load_teacher(path, map_location=device)
    cfg = extra.get("config", {})
    seq_len = seq_len or cfg.get("seq_len", 16)
    loss_steps = cfg.get("loss_steps", 0) if loss_steps is None else loss_steps
    if loss_steps >= seq_len:  # a shorter window than the run's: every transition is scored
        loss_steps = 0
    vocabs = {n: Vocab.from_json(v) for n, v in extra.get("vocabs", {}).items()}
    source = resolve(dataset)
    ds = ldd_data.open(source)
    missing = [n for n in model.inputs if n not in ds.field_names and n not in ds.episodes.column_names]
    if missing:
        raise InputError(f"{source}: the model reads fields {missing} that this dataset does not have")
    ep = ds.episodes
    splits = list(dict.fromkeys(ep["split"].to_pylist()))
    if split is not None and split not in splits:
        raise ConfigError(f"--split {split}: {source} has no such split (its splits: {', '.join(splits)})")
    lengths = [n for n, s in zip(ep["length"].to_pylist(), ep["split"].to_pylist()) if split in (None, s)]
    if max(lengths, default=0) < 2:
        raise InputError(f"{source}{f' split {split}' if split else ''}: nothing to evaluate: no episode "
                         f"has two steps (a transition)")
    if max(lengths) < seq_len + 1:
        log.warning("%s: windows of %d steps (--seq-len %d + 1) are longer than every episode (the longest "
                    "has %d): each window is one whole episode, padded", source, seq_len + 1, seq_len,
                    max(lengths))
    step = [n for n in model.fields if model.fields[n].kind != "episode_text"]
    episode = [n for n in model.fields if model.fields[n].kind == "episode_text"]
    text_len = next((model.fields[n].shape[0] for n in step if model.fields[n].kind == "text"), 32)
    ep_len = next((model.fields[n].shape[0] for n in episode), 128)
    stream = WindowStream(ds, batch_size=batch_size, seq_len=seq_len + 1, fields=step, episode_text=episode,
                          text_len=text_len, episode_text_len=ep_len, split=split, seed=seed, mode="random",
                          num_batches=batches, prefetch=0, vocabs=vocabs)
    ignore = 0 if model.fields[model.target].kind in ("text", "episode_text") else None
    model.to(torch.device(device))
    return evaluate(model, stream, model.target, model.inputs, loss_steps, ignore, torch.device(device))
