"""Typed configs, one per command. The CLI options are generated from the dataclass fields (the
``help`` metadata is the option's help, ``low`` / ``high`` / ``choices`` its range, checked by click
and again when a config is made in Python), and the resolved config is saved in every run directory."""
from __future__ import annotations

import dataclasses
import json
import typing
from dataclasses import dataclass, field
from typing import Any

import click


class ConfigError(ValueError):
    """A setting that cannot work: out of range, or not with this dataset or run. A usage error
    (``ldd-train`` exits 2); the message names the option."""


class InputError(ValueError):
    """Data or a file given to a command that it cannot use (no trainable transition, no run to
    resume, not a model file). ``ldd-train`` prints it as one ``Error:`` line and exits 1."""


def _help(text: str, *, low: float | None = None, high: float | None = None, low_open: bool = False,
          high_open: bool = False, choices: tuple[str, ...] | None = None, **kw) -> Any:
    """A field with its option's help and, optionally, its range (``low`` / ``high``, inclusive unless
    ``*_open``) or its choices."""
    meta = {"help": text}
    if low is not None or high is not None:
        meta["range"] = (low, high, low_open, high_open)
    if choices is not None:
        meta["choices"] = tuple(choices)
    return field(metadata=meta, **kw)


@dataclass
class PretrainConfig:
    dataset: str = _help("dataset name from the registry (pipelines/datasets.toml), a dataset directory, "
                         "an exported Hub folder or a Hub repo id", default="")
    out: str = _help("run directory (default runs/pretrain-<dataset name>)", default="")
    objective: str = _help("dynamics (next-observation prediction: LDD's teacher) | vae (reconstruct the "
                           "current observation through a KL-regularised latent, loops/vae.py; --head-args "
                           "latent, beta)",
                           default="dynamics", choices=("dynamics", "vae"))
    model: str = _help("encoder: nethack | grid_text | emma | text (default: chosen from the dataset's "
                       "fields)", default="")
    model_size: str = _help("the encoder's named size where it has them (grid_text: small | paper, the "
                            "paper's SIR sizes); the same as --model-args size=NAME", default="")
    model_args: dict = _help("encoder settings, KEY=VALUE (JSON values), e.g. hidden=128",
                             default_factory=dict)
    head_args: dict = _help("dynamics decoder settings, KEY=VALUE (hidden, coarse, stride; "
                            "decoder=gate|copy: "
                            "the keep/change gate, nethack's default, or the copy prior; keep: the "
                            "gate's initial keep probability, 0.99)",
                            default_factory=dict)
    target: str = _help("field to predict at the next step (default: tty_chars, else the first grid of ids, "
                        "else 'observation')", default="")
    drop: list = _help("fields to remove from the model's input, comma-separated (the language ablations: "
                       "message,status for NetHack no-msg,stats; caption for Touchdown no-desc)",
                       default_factory=list)
    steps: int = _help("optimiser steps", default=1000, low=1)
    batch_size: int = _help("windows per step, over all DDP processes", default=16, low=1)
    seq_len: int = _help("transitions per window (the stream reads seq_len + 1 steps)", default=16, low=1)
    loss_steps: int = _help("predict only the last N transitions of each window (0 = all); the core "
                            "still reads the whole window", default=0, low=0)
    mode: str = _help("window sampling: random (uniform windows) | lanes (episodes back to back)",
                      default="random", choices=("random", "lanes"))
    lr: float = _help("peak AdamW learning rate (reached after --warmup)", default=2e-3, low=0,
                      low_open=True)
    schedule: str = _help("learning-rate decay after the warm-up: cosine | linear (to --lr-final x --lr at "
                          "the last step) | constant", default="cosine",
                          choices=("cosine", "linear", "constant"))
    warmup: float = _help("linear learning-rate warm-up from 0: a fraction of --steps when < 1, else a "
                          "number of steps", default=0.05, low=0)
    lr_final: float = _help("learning rate at the last step, as a fraction of --lr", default=0.1, low=0,
                            high=1)
    weight_decay: float = _help("AdamW weight decay of weight matrices and kernels (biases, embeddings and "
                                "the decoder's copy prior are not decayed)", default=0.0, low=0)
    grad_clip: float = _help("gradient norm clip (0 = off)", default=1.0, low=0)
    seed: int = _help("seed of the model initialisation and the data order", default=0, low=0)
    text_len: int = _help("tokens kept per step text field", default=32, low=1)
    episode_text_len: int = _help("tokens kept per episode text field (manual, task)", default=128,
                                low=1)
    train_split: str = _help("split to train on (default: 'train' when the dataset has it; else every split "
                             "that is not held out)", default="")
    eval_split: str = _help("held-out split (default: the dataset's first of dev, val*, eval*, test* other "
                            "than the training split; else a --holdout fraction of the training episodes)",
                            default="")
    holdout: float = _help("fraction of the training episodes held out for evaluation when the dataset has "
                           "no held-out split", default=0.1, low=0, high=1, high_open=True)
    eval_every: int = _help("steps between held-out evaluations, plus one of the untrained model at step 0 "
                            "(0 = only at the end)", default=200, low=0)
    eval_batches: int = _help("batches per held-out evaluation", default=8, low=0)
    select: str = _help("weights written to teacher.pt: best (the evaluation with the highest held-out cell "
                        "accuracy; its step is in config.json and result.json) | last", default="best",
                        choices=("best", "last"))
    checkpoint_every: int = _help("steps between checkpoints (0 = only at the end)", default=200, low=0)
    keep_checkpoints: int = _help("checkpoints kept besides the last (0 = all)", default=3, low=0)
    log_every: int = _help("steps between metric rows", default=10, low=1)
    threads: int = _help("torch CPU threads per process (0 = torch's default)", default=0, low=0)
    prefetch: int = _help("batches prepared ahead by the stream's background thread", default=2, low=0)
    device: str = _help("cpu | cuda | cuda:N", default="cpu")
    progress: bool = _help("show a progress bar", default=True)

    def __post_init__(self):
        check_ranges(self)
        if self.loss_steps > self.seq_len:
            raise ConfigError(f"--loss-steps {self.loss_steps}: more than the window's {self.seq_len} "
                              f"transitions (--seq-len)")


def option_name(name: str) -> str:
    return "--" + name.replace("_", "-")


def _range_text(low, high, low_open, high_open) -> str:
    parts = []
    if low is not None:
        parts.append(f"{'>' if low_open else '>='} {low}")
    if high is not None:
        parts.append(f"{'<' if high_open else '<='} {high}")
    return " and ".join(parts)


def check_ranges(cfg) -> None:
    """Raise :class:`ConfigError` naming the option when a field is outside its ``low`` / ``high`` /
    ``choices`` (what the click types check on the command line, for configs made in Python)."""
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if "choices" in f.metadata and v not in f.metadata["choices"]:
            raise ConfigError(f"{option_name(f.name)} {v!r}: not one of {', '.join(f.metadata['choices'])}")
        if "range" not in f.metadata or v is None:
            continue
        low, high, low_open, high_open = f.metadata["range"]
        if ((low is not None and (v < low or (low_open and v == low)))
                or (high is not None and (v > high or (high_open and v == high)))):
            raise ConfigError(f"{option_name(f.name)} {v}: must be {_range_text(*f.metadata['range'])}")


def _click_type(typ, meta: dict):
    """The click type of a field: its range or choices when it has them."""
    if "choices" in meta:
        return click.Choice(meta["choices"])
    if "range" in meta and typ in (int, float):
        low, high, low_open, high_open = meta["range"]
        kind = click.IntRange if typ is int else click.FloatRange
        return kind(low, high, min_open=low_open, max_open=high_open)
    return typ


def _parse_kv(items: tuple[str, ...], name: str) -> dict:
    out = {}
    for it in items:
        if "=" not in it:
            raise click.BadParameter(f"{it!r} is not KEY=VALUE", param_hint=name)
        k, v = it.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def click_options(cls, skip: tuple[str, ...] = ()):
    """Decorator adding one ``--option`` per dataclass field (lists comma-separated, dicts as
    repeated KEY=VALUE, bools as --x/--no-x). Options default to None so a resumed run can tell
    what the user set from what they left."""
    hints = typing.get_type_hints(cls)

    def deco(fn):
        for f in reversed(dataclasses.fields(cls)):
            if f.name in skip:
                continue
            typ, flag, help_ = hints[f.name], "--" + f.name.replace("_", "-"), f.metadata.get("help", "")
            help_ = f"{help_}  [default: {_default_text(f, typ)}]"  # options default to None: say it here
            if typ is bool:
                fn = click.option(f"{flag}/--no-{f.name.replace('_', '-')}", default=None, help=help_)(fn)
            elif typ is dict:
                fn = click.option(flag, multiple=True, help=help_)(fn)
            elif typ is list:
                fn = click.option(flag, default=None, help=help_)(fn)
            else:
                fn = click.option(flag, type=_click_type(typ, f.metadata), default=None, help=help_)(fn)
        return fn
    return deco


def _default_text(f: dataclasses.Field, typ) -> str:
    """A field's default as ``--help`` shows it (the options themselves default to None)."""
    v = f.default_factory() if f.default is dataclasses.MISSING else f.default
    if typ is bool:
        return ("--" if v else "--no-") + f.name.replace("_", "-")
    if typ is dict:
        return " ".join(f"{k}={json.dumps(x)}" for k, x in v.items()) or "none"
    if typ is list:
        return ",".join(map(str, v)) or "none"
    return "none" if v == "" else str(v)


def from_options(cls, options: dict, base: Any | None = None):
    """A config from click's option values; options left unset keep ``base``'s (or the defaults)."""
    hints = typing.get_type_hints(cls)
    cfg = base if base is not None else cls()
    changes = {}
    for f in dataclasses.fields(cls):
        v = options.get(f.name)
        if v is None or (hints[f.name] is dict and not v):
            continue
        if hints[f.name] is dict:
            v = _parse_kv(v, "--" + f.name.replace("_", "-"))
        elif hints[f.name] is list:
            v = [s.strip() for s in v.split(",") if s.strip()]
        changes[f.name] = v
    return dataclasses.replace(cfg, **changes), changes


def to_dict(cfg) -> dict:
    return dataclasses.asdict(cfg)


def from_dict(cls, d: dict):
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(d) - names
    if unknown:
        raise ValueError(f"unknown {cls.__name__} keys {sorted(unknown)}")
    return cls(**d)
