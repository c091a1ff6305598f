"""``ldd-train idm``: fit an inverse-dynamics model (two consecutive observations and the episode's
language -> the action between them) on a dataset whose actions were logged, so that it can label
the action-free demonstrations of the same game (``ldd-data label``, the ``idm`` labeller below).

Reads top to bottom as pretraining does: resolve the dataset and the held-out episodes (the same
rule, ``pretrain.episode_sets``), build the stream and the model from the data's fields, then the loop
(random windows -> the action between each step and the next -> cross-entropy -> AdamW), with metrics,
held-out evaluation and checkpoints on the way. The run directory is a pretraining run's: config.json,
episodes.json, metrics.csv, tb/, checkpoints/ (resume exactly with ``--resume``), and at the end
``idm.pt`` (the model, plain data), ``eval.json`` (accuracy on every held-out transition, the
majority-action baseline's on the same transitions, per-class recall) and ``labeller.json``.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

import ldd_data

from ..config import ConfigError, InputError, to_dict
from ..data import WindowStream
from ..data.vocab import Vocab
from ..models import ENCODERS, FieldInfo, default_encoder
from ..models.agent_file import read_model_file, write_model_file
from ..models.inverse import InverseModel
from ..objectives.inverse import action_terms, confusion, confusion_summary, pair_targets
from ..registry import resolve
from .configs import IdmConfig
from .harness import (action_row, action_sums, add_action_terms, due, open_metrics, optimise,
                      progress_bar, resolve_run, resume_from, save_checkpoint, selection_summary,
                      training_device, write_run_files)
from .pretrain import available_fields, episode_sets, field_infos, stream_selection

log = logging.getLogger(__name__)

CHECKPOINT_VERSION = 1
MODEL_FILE = "idm.pt"
RESUMABLE_CHANGES = {"steps", "eval_every", "checkpoint_every", "log_every", "progress", "threads",
                     "prefetch", "device", "keep_checkpoints"}
METRIC_COLUMNS = ["loss", "acc", "count", "majority_acc", "frames_per_s", "elapsed_s"]


# --------------------------------------------------------------------------- shared with bc
def input_fields(ds, encoder: str, drop) -> tuple[str, list[str], list[str]]:
    """(encoder, step fields, episode text fields) an encoder reads from ``ds``, minus ``drop``."""
    avail = available_fields(ds)
    unknown = set(drop) - set(avail)
    if unknown:
        raise ConfigError(f"--drop: {ds.name}: no fields {sorted(unknown)} (fields: {sorted(avail)})")
    encoder = encoder or default_encoder(avail)
    if encoder not in ENCODERS:
        raise ConfigError(f"--model: unknown model {encoder!r}; known: {sorted(ENCODERS)}")
    wanted = [n for n in ENCODERS[encoder].wants(avail) if n not in set(drop) and avail[n] != "action"]
    return encoder, [n for n in wanted if avail[n] != "episode_text"], \
        [n for n in wanted if avail[n] == "episode_text"]


def dataset_actions(ds) -> int:
    """The largest logged action + 1 (0 when the dataset has none)."""
    st = (ds.manifest.get("stats") or {}).get("steps", {}).get("action") or {}
    return int(st["max"]) + 1 if st.get("count") and st.get("max") is not None else 0


def frames(ds, start: int, stop: int, fields: dict[str, FieldInfo], vocabs: dict[str, Vocab],
           episode_text: dict[str, str | None]) -> dict[str, torch.Tensor]:
    """Steps ``[start, stop)`` of one episode as a model's ``[1, n, ...]`` input, as the stream gives them
    (text as the same token ids; ``episode_text``: that episode's value of each episode text field)."""
    step_names = [n for n, f in fields.items() if f.kind != "episode_text"]
    data = ds.steps(start, stop, step_names)
    out = {}
    n = stop - start
    for name, f in fields.items():
        if f.kind == "episode_text":
            ids = vocabs[name].encode(episode_text.get(name), int(f.shape[0]))
            out[name] = torch.from_numpy(np.broadcast_to(ids, (n, len(ids))).copy())
        elif f.kind == "text":
            L = int(f.shape[0])
            out[name] = torch.from_numpy(np.stack([vocabs[name].encode(s, L) for s in data[name]]))
        else:
            a = np.asarray(data[name])
            out[name] = torch.from_numpy(a.astype(np.int64) if a.dtype in (np.uint16, np.uint32) else a)
    return {k: v.unsqueeze(0) for k, v in out.items()}


@torch.no_grad()
def episode_probabilities(model: InverseModel, ds, row: int, vocabs: dict[str, Vocab], chunk: int = 256,
                          device: torch.device | str = "cpu") -> torch.Tensor:
    """Action probabilities ``[length - 1, A]`` of each transition of episode row ``row``, read in
    chunks of ``chunk`` steps that overlap by one (the model reads frames one by one)."""
    ep = ds.episodes
    off, length = int(ep["offset"][row].as_py()), int(ep["length"][row].as_py())
    text = {n: ep[n][row].as_py() for n, f in model.fields.items() if f.kind == "episode_text"}
    parts = []
    for a in range(0, max(length - 1, 0), chunk):
        b = min(length, a + chunk + 1)
        x = {k: v.to(device) for k, v in frames(ds, off + a, off + b, model.fields, vocabs, text).items()}
        parts.append(torch.softmax(model(x)[0].float(), -1).cpu())
    return torch.cat(parts) if parts else torch.zeros(0, model.n_actions)


def evaluate_episodes(model: InverseModel, ds, episode_ids, vocabs, majority: int | None,
                      device="cpu") -> dict[str, Any]:
    """Accuracy on every logged transition of ``episode_ids``, per class, and the majority baseline's."""
    was = model.training
    model.eval()
    rows = {int(e): i for i, e in enumerate(ds.episodes["episode_id"].to_numpy())}
    conf = torch.zeros(model.n_actions, model.n_actions, dtype=torch.long)
    for e in episode_ids:
        r = rows[int(e)]
        off, length = int(ds.episodes["offset"][r].as_py()), int(ds.episodes["length"][r].as_py())
        if length < 2:
            continue
        act = torch.from_numpy(np.asarray(ds.steps(off, off + length - 1, ["action"])["action"], np.int64))
        pred = episode_probabilities(model, ds, r, vocabs, device=device).argmax(-1)
        ok = (act >= 0) & (act < model.n_actions)
        conf += confusion(pred[ok], act[ok], model.n_actions)
    model.train(was)
    return confusion_summary(conf, majority, action_names(ds, model.n_actions))


def action_names(ds, n_actions: int) -> list[str] | None:
    """Per-class names of ``eval.json``: NetHack keys as ``ldd-data show`` names them (``'h'``, ``CR``),
    else None (the action numbers)."""
    from ldd_data.show import key_name, keypress_actions
    return [key_name(i) for i in range(n_actions)] if keypress_actions(ds) else None


def majority_action(ds, episode_ids) -> tuple[int, dict[int, int]]:
    """The most frequent logged action of ``episode_ids`` (the baseline's prediction) and the counts."""
    ep = ds.episodes
    keep = np.isin(ep["episode_id"].to_numpy(), np.asarray(list(episode_ids), np.int64))
    counts: dict[int, int] = {}
    for off, length in zip(ep["offset"].to_numpy()[keep], ep["length"].to_numpy()[keep]):
        a = np.asarray(ds.steps(int(off), int(off + length), ["action"])["action"])
        for v, c in zip(*np.unique(a[a >= 0], return_counts=True)):
            counts[int(v)] = counts.get(int(v), 0) + int(c)
    return (max(counts, key=lambda k: (counts[k], -k)) if counts else 0), counts


# --------------------------------------------------------------------------- the loop
def train_idm(cfg: IdmConfig, resume: bool = False, changed: set[str] | None = None) -> dict[str, Any]:
    cfg, run, start = resolve_run(IdmConfig, cfg, set(changed or ()), resume, "idm", RESUMABLE_CHANGES)
    device = training_device(cfg)
    source = resolve(cfg.dataset)
    ds = ldd_data.open(source)
    n_actions = cfg.n_actions or dataset_actions(ds)
    if not n_actions:
        raise InputError(f"{source}: no logged actions to learn from (record the dataset with "
                         f"`ldd-data ingest rollouts --with-actions`, or ttyrec keypresses)")
    encoder, step_fields, episode_text = input_fields(ds, cfg.model, cfg.drop)
    train_sel, eval_sel = episode_sets(ds, cfg)
    if not train_sel["episodes"]:
        raise InputError(f"{source}: no training episodes ({selection_summary(train_sel)})")
    log.info("training on %s; held out: %s", selection_summary(train_sel), selection_summary(eval_sel))
    train = WindowStream(ds, batch_size=cfg.batch_size, seq_len=cfg.seq_len, mode="random",
                         fields=[*step_fields, "action"], text_len=cfg.text_len, episode_text=episode_text,
                         episode_text_len=cfg.episode_text_len, seed=cfg.seed, prefetch=cfg.prefetch,
                         **stream_selection(train_sel))
    infos = {n: f for n, f in field_infos(train, episode_text).items() if n != "action"}
    torch.manual_seed(cfg.seed)
    try:
        model = InverseModel(encoder, infos, n_actions, cfg.model_args, cfg.head_args).to(device)
    except (TypeError, ValueError, RuntimeError, KeyError) as e:
        raise ConfigError(f"--model-args {cfg.model_args} / --head-args {cfg.head_args}: the {encoder} "
                          f"inverse model cannot be built with them ({type(e).__name__}: {e})") from None
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    majority, counts = majority_action(ds, train_sel["episodes"])
    step, acc = 0, action_sums("major")
    if start is not None:
        step, acc = resume_from(run, start, "idm", "an idm", CHECKPOINT_VERSION, model, opt, train)
        log.info("resuming %s from step %d", run.path, start)
    write_run_files(run, {
        "config": to_dict(cfg), "model": model.spec(), "parameters": model.parameter_counts(),
        "dataset": {"source": source, "name": ds.name, "fields": step_fields, "episode_text": episode_text,
                    "train": selection_summary(train_sel), "eval": selection_summary(eval_sel),
                    "train_action_counts": counts}}, train_sel, eval_sel)
    metrics = open_metrics(run, METRIC_COLUMNS, start, resume)
    vocabs = train.vocabs
    bar = progress_bar(cfg, step, "idm")
    it, t0 = iter(train), time.perf_counter()
    t_row = t0
    while step < cfg.steps:
        batch = {k: v.to(device) for k, v in next(it).items()}
        action, valid = pair_targets(batch)
        terms = action_terms(model(batch), action, valid)
        optimise(opt, terms["loss"], model.parameters(), cfg.grad_clip)
        step += 1
        add_action_terms(acc, terms, batch["mask"].sum())
        acc["major"] += float(((action == majority) & valid).sum())
        if due(step, cfg.log_every, cfg.steps):
            now = time.perf_counter()
            row = action_row(acc, now - t0, now - t_row, majority_acc=acc["major"] / max(acc["count"], 1))
            t_row = now
            metrics.log(step, "train", row)
            bar.set_postfix(loss=f"{row['loss']:.3f}", acc=f"{row['acc']:.3f}")
            acc = action_sums("major")
        if cfg.eval_every and step % cfg.eval_every == 0 and step < cfg.steps and eval_sel["episodes"]:
            some = eval_sel["episodes"][:cfg.eval_episodes]
            ev = evaluate_episodes(model, ds, some, vocabs, majority, device)
            metrics.log(step, "eval", {"acc": ev["accuracy"], "count": ev["count"],
                                       "majority_acc": ev["majority_accuracy"]})
        if due(step, cfg.checkpoint_every, cfg.steps):
            save_checkpoint(run, step, "idm", CHECKPOINT_VERSION, cfg, model, opt, train, acc,
                            vocabs={n: v.to_json() for n, v in vocabs.items()})
        bar.update(1)
    bar.close()
    final = evaluate_episodes(model, ds, eval_sel["episodes"], vocabs, majority, device) \
        if eval_sel["episodes"] else {}
    if final:
        metrics.log(step, "eval", {"acc": final["accuracy"], "count": final["count"],
                                   "majority_acc": final["majority_accuracy"]})
    metrics.close()
    run.write_json("eval.json", {"split": selection_summary(eval_sel), **final})
    save_model(model, run.path / MODEL_FILE, {
        "config": to_dict(cfg), "steps": step, "eval": final, "dataset": source, "majority": majority,
        "vocabs": {n: v.to_json() for n, v in vocabs.items()}})
    run.write_json("labeller.json", {"labeller": "idm", "model": MODEL_FILE})
    result = {"run": str(run.path), "steps": step, "n_actions": n_actions,
              "eval": {k: final.get(k) for k in ("count", "accuracy", "majority_action",
                                                 "majority_accuracy")},
              "parameters": model.parameter_counts()}
    run.write_json("result.json", result)
    return result


def save_model(model: InverseModel, path: Path, extra: dict) -> None:
    write_model_file(path, "idm", model, extra)


def load_model(path: str | Path) -> tuple[InverseModel, dict]:
    """(model, extra) from ``idm.pt`` or a run directory holding one (plain data only)."""
    path = Path(path)
    if path.is_dir():
        path = path / MODEL_FILE
    model, extra = read_model_file(path, "idm", InverseModel, what="inverse model",
                                   not_ours="an ldd inverse-dynamics model (made by ldd-train idm)",
                                   unusable="a usable inverse model")
    return model.eval(), extra


# --------------------------------------------------------------------------- the labeller
class IdmLabeller:
    """``ldd-data label``'s view of an idm run: the arg-max action of each transition and its probability
    (an episode's last step: none)."""

    def __init__(self, run_dir: str | Path):
        path = Path(run_dir) / MODEL_FILE
        self.model, self.extra = load_model(path)
        self.vocabs = {n: Vocab.from_json(v) for n, v in self.extra.get("vocabs", {}).items()}
        self.n_actions = self.model.n_actions
        self.identity = {"kind": "idm", "run": str(Path(run_dir).resolve()), "file": MODEL_FILE,
                         "sha256": ldd_data.sha256_file(path), "steps": self.extra.get("steps"),
                         "trained_on": self.extra.get("dataset"),
                         "held_out_accuracy": (self.extra.get("eval") or {}).get("accuracy")}

    def label(self, ds, start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
        check_fields(ds, self.model)
        act = np.full(stop - start, -1, np.int64)
        conf = np.full(stop - start, np.nan, np.float32)
        ep = ds.episodes
        offs, lens = ep["offset"].to_numpy(), ep["length"].to_numpy()
        for r in np.nonzero((offs >= start) & (offs < stop))[0]:
            p = episode_probabilities(self.model, ds, int(r), self.vocabs)
            if len(p):
                best, a = p.max(-1)
                at = int(offs[r]) - start
                act[at:at + len(p)] = a.numpy()
                conf[at:at + len(p)] = best.numpy()
            if offs[r] + lens[r] > stop:
                raise InputError(f"{ds.name}: episode row {r} runs past step {stop} (a shard holds whole "
                                 f"episodes)")
        return act, conf


def check_fields(ds, model) -> None:
    """Refuse, naming them, the model's input fields that ``ds`` lacks or holds in another shape."""
    spec = {f.name: f for f in ds.fields}
    ep_cols = set(ds.episodes.column_names)
    bad = [n for n, f in model.fields.items()
           if (f.kind == "episode_text" and n not in ep_cols) or (f.kind != "episode_text" and (
               n not in spec or (f.kind not in ("text",) and tuple(spec[n].shape) != tuple(f.shape))))]
    if bad:
        raise InputError(f"{ds.name}: the model reads fields {bad} that this dataset lacks or holds in "
                         f"another shape (its fields: {[f.name for f in ds.fields]})")


def open_labeller(run_dir: str | Path) -> IdmLabeller:
    """The ``ldd.labellers`` entry point ``idm``."""
    return IdmLabeller(run_dir)
