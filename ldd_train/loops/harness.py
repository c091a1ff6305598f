"""What every training loop of ``ldd_train/loops`` does the same way, in one place: the run directory
and its ``--resume`` rule, the device, the files that record what a run read (config.json,
episodes.json, metrics.csv), resuming from and writing a checkpoint of one process, the progress bar,
the optimiser step, the "is it due" test of metric rows, evaluations and checkpoints, and the metric
row of an action loss (bc, idm). The loops themselves (``pretrain``, ``idm``, ``bc``, ``vae``) stay
readable top to bottom and call these.
"""
from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Any

import torch

from .. import __version__
from ..config import ConfigError, InputError, from_dict, to_dict
from ..runs import Metrics, RunDir, rng_state, set_rng_state


# --------------------------------------------------------------------------- the run directory
def resolve_run(cls, cfg, changed: set[str], resume: bool, prefix: str, resumable: set[str]):
    """(config, run dir, checkpoint step to resume or None): the saved config wins on --resume, except
    the settings in ``resumable``; another changed setting is a ConfigError naming it."""
    name = Path(cfg.dataset.rstrip("/")).name or "dataset"
    cfg = dataclasses.replace(cfg, out=cfg.out or f"runs/{prefix}-{name}")
    run = RunDir(cfg.out)
    step = run.resume_step(resume)
    if resume and not (run.path / "config.json").exists():
        what = "no such directory" if not run.path.exists() else "no run there (no config.json)"
        raise InputError(f"{cfg.out}: --resume: {what}; start one without --resume")
    if resume:
        saved = from_dict(cls, run.read_json("config.json")["config"])
        clash = {k: (getattr(saved, k), getattr(cfg, k)) for k in changed - resumable - {"out"}
                 if getattr(saved, k) != getattr(cfg, k)}
        if clash:
            raise ConfigError(f"--resume: these settings differ from the saved run {cfg.out}: {clash}")
        cfg = dataclasses.replace(saved, **{k: getattr(cfg, k) for k in changed & resumable})
    return cfg, run, step


def device_of(name: str) -> torch.device:
    try:
        device = torch.device(name)
    except RuntimeError as e:
        raise ConfigError(f"--device {name}: {str(e).splitlines()[0]}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"--device {name}: this torch has no CUDA device (torch {torch.__version__})")
    return device


def training_device(cfg) -> torch.device:
    """``cfg.device``, checked, after setting torch's CPU threads to ``cfg.threads`` (0: its default)."""
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    return device_of(cfg.device)


def selection_summary(sel: dict) -> dict:
    """What config.json says of an episode set: its split by name (or the fraction held out of which
    split), and how many episodes."""
    if "holdout" in sel:
        return {"holdout": sel["holdout"], "of": sel["of"], "episodes": len(sel["episodes"])}
    return {"split": sel["split"], "episodes": len(sel["episodes"])}


def write_run_files(run: RunDir, config: dict, train_sel: dict, eval_sel: dict) -> None:
    """config.json (``config`` plus the versions and the command line) and episodes.json: exactly which
    episodes trained and which were held out (by id), so that a result can be audited."""
    run.write_json("config.json", {**config, "ldd_version": __version__, "torch": torch.__version__,
                                   "command": " ".join(sys.argv)})
    run.write_json("episodes.json", {
        "train": {**selection_summary(train_sel), "episode_ids": train_sel["episodes"]},
        "eval": {**selection_summary(eval_sel), "episode_ids": eval_sel["episodes"]}})


def open_metrics(run: RunDir, columns, start: int | None, resume: bool, fewer_ok: bool = False) -> Metrics:
    """metrics.csv, keeping the rows up to the resumed checkpoint (all of them on a --resume that found
    none, so that a run stopped before its first checkpoint keeps its rows); ``fewer_ok``: see
    :class:`~ldd_train.runs.Metrics`."""
    return Metrics(run, columns, resume_step=start if start is not None else (-1 if resume else None),
                   fewer_ok=fewer_ok)


# --------------------------------------------------------------------------- checkpoints (one process)
def resume_from(run: RunDir, start: int, kind: str, what: str, version: int, model, opt, stream
                ) -> tuple[int, dict]:
    """Load checkpoint ``start`` of a ``kind`` run into ``model``, ``opt``, ``stream`` and the RNGs;
    (step, metric sums). ``what``: the kind as the error names it ("a bc")."""
    ck = run.load(start)
    if ck.get("version") != version or ck.get("kind") != kind:
        raise InputError(f"{run.path}: checkpoint {start} is not {what} checkpoint of version {version}")
    model.load_state_dict(ck["model"])
    opt.load_state_dict(ck["optimizer"])
    try:
        stream.load_state_dict(ck["stream"])
    except ValueError as e:
        raise InputError(f"{run.path}: checkpoint {start} was read from other data ({e})") from None
    set_rng_state(ck["rng"])
    return ck["step"], dict(ck["acc"])


def save_checkpoint(run: RunDir, step: int, kind: str, version: int, cfg, model, opt, stream, acc: dict,
                    **extra: Any) -> None:
    """Everything :func:`resume_from` needs to continue exactly (plus ``extra``), keeping
    ``cfg.keep_checkpoints`` besides the last."""
    run.save(step, {"version": version, "kind": kind, "step": step, "spec": model.spec(),
                    "model": model.state_dict(), "optimizer": opt.state_dict(),
                    "stream": stream.state_dict(), "rng": rng_state(), "acc": dict(acc),
                    "config": to_dict(cfg), **extra}, keep=cfg.keep_checkpoints)


# --------------------------------------------------------------------------- the loop's parts
def progress_bar(cfg, step: int, desc: str):
    """A tqdm bar from ``step`` to ``cfg.steps`` (drawing nothing with ``--no-progress``)."""
    from tqdm import tqdm
    return tqdm(total=cfg.steps, initial=step, desc=desc, unit="step", dynamic_ncols=True,
                disable=not cfg.progress)


def optimise(opt: torch.optim.Optimizer, loss: torch.Tensor, parameters, grad_clip: float) -> None:
    """One optimiser step on ``loss`` (gradient norm clipped to ``grad_clip`` unless 0)."""
    opt.zero_grad(set_to_none=True)
    loss.backward()
    if grad_clip:
        torch.nn.utils.clip_grad_norm_(parameters, grad_clip)
    opt.step()


def due(step: int, every: int, steps: int) -> bool:
    """Whether a periodic task runs after ``step``: every ``every`` steps (0 = never) and at the last."""
    return bool(every and step % every == 0) or step == steps


def action_sums(*extra: str) -> dict[str, float]:
    """The sums behind a metric row of an action loss (and of ``extra`` counts)."""
    return {"loss": 0.0, "right": 0.0, "count": 0.0, **dict.fromkeys(extra, 0.0), "n": 0, "frames": 0.0}


def add_action_terms(acc: dict, terms: dict[str, torch.Tensor], frames: torch.Tensor) -> None:
    acc["loss"] += float(terms["loss"].detach())
    acc["right"] += float(terms["right"])
    acc["count"] += float(terms["count"])
    acc["n"] += 1
    acc["frames"] += float(frames)


def action_row(acc: dict, seconds: float, interval: float | None = None, **more: float) -> dict[str, float]:
    """Mean loss, accuracy over the known actions, their count (then ``more``) and the speed: the sums'
    frames over ``interval`` (the seconds since the last row; ``seconds`` is the whole run's)."""
    return {"loss": acc["loss"] / max(acc["n"], 1), "acc": acc["right"] / max(acc["count"], 1),
            "count": acc["count"], **more,
            "frames_per_s": acc["frames"] / max(seconds if interval is None else interval, 1e-9),
            "elapsed_s": seconds}
