"""Dynamics accuracy of a trained model (a teacher file) on any dataset with the same fields, e.g.
held-out expert demonstrations for a model trained on random-policy rollouts."""
from __future__ import annotations

from typing import Any

import torch

import ldd_data

from ..data import Vocab, WindowStream
from ..evaluation import evaluate
from ..models import load_teacher
from ..registry import resolve


def evaluate_teacher(model_path: str, dataset: str, batches: int = 16, batch_size: int = 16,
                     seq_len: int | None = None,
                     loss_steps: int | None = None, split: str | None = None, seed: int = 1,
                     device: str = "cpu") -> dict[str, Any]:
    model, extra = load_teacher(model_path, map_location=device)
    cfg = extra.get("config", {})
    seq_len = seq_len or cfg.get("seq_len", 16)
    loss_steps = cfg.get("loss_steps", 0) if loss_steps is None else loss_steps
    vocabs = {n: Vocab.from_json(v) for n, v in extra.get("vocabs", {}).items()}
    ds = ldd_data.open(resolve(dataset))
    missing = [n for n in model.inputs if n not in ds.field_names and n not in ds.episodes.column_names]
    if missing:
        raise KeyError(f"{ds.name}: the model reads fields {missing} that this dataset does not have")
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
