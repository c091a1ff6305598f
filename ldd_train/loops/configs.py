"""The typed configs of ``ldd-train idm`` and ``ldd-train bc`` (one per command; their fields are the
commands' options, the resolved values are saved in each run directory). In a module of their own,
without torch, so that ``ldd-train --help`` does not import it.

The fields both commands have, with the same help, are defined once (:data:`SHARED`); a config is made
by :func:`training_config` from its fields in order, each its own ``(name, type, field)`` or the name
of a shared one (so ``--help`` and config.json keep that order).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import Field, make_dataclass
from typing import Any

from ..config import _help, check_ranges

# name -> (type, a fresh field): the options of every training loop here
SHARED: dict[str, tuple[type, Callable[[], Any]]] = {
    "steps": (int, lambda: _help("optimiser steps", default=1000, low=1)),
    "batch_size": (int, lambda: _help("windows per step", default=16, low=1)),
    "lr": (float, lambda: _help("AdamW learning rate", default=1e-3, low=0, low_open=True)),
    "weight_decay": (float, lambda: _help("AdamW weight decay", default=0.0, low=0)),
    "grad_clip": (float, lambda: _help("gradient norm clip (0 = off)", default=1.0, low=0)),
    "seed": (int, lambda: _help("seed of the model initialisation and the data order", default=0, low=0)),
    "text_len": (int, lambda: _help("tokens kept per step text field", default=32, low=1)),
    "episode_text_len": (int, lambda: _help("tokens kept per episode text field (manual, task)",
                                              default=128, low=1)),
    "train_split": (str, lambda: _help("split to train on (the rule of ldd-train pretrain)", default="")),
    "holdout": (float, lambda: _help("fraction of the training episodes held out when there is no "
                                       "held-out split", default=0.1, low=0, high=1, high_open=True)),
    "checkpoint_every": (int, lambda: _help("steps between checkpoints (0 = only at the end)", default=200,
                                              low=0)),
    "keep_checkpoints": (int, lambda: _help("checkpoints kept besides the last (0 = all)", default=3,
                                              low=0)),
    "log_every": (int, lambda: _help("steps between metric rows", default=10, low=1)),
    "threads": (int, lambda: _help("torch CPU threads (0 = torch's default)", default=0, low=0)),
    "prefetch": (int, lambda: _help("batches prepared ahead by the stream's background thread", default=2,
                                      low=0)),
    "device": (str, lambda: _help("cpu | cuda | cuda:N", default="cpu")),
    "progress": (bool, lambda: _help("show a progress bar", default=True)),
}
OPTIMISATION = ("lr", "weight_decay", "grad_clip", "seed", "text_len", "episode_text_len", "train_split")
RUN_CONTROL = ("checkpoint_every", "keep_checkpoints", "log_every", "threads", "prefetch", "device",
               "progress")


def training_config(name: str, *fields: tuple[str, type, Field] | str) -> type:
    """The config dataclass ``name`` with ``fields`` in order, each ``(name, type, field)`` or the name
    of a :data:`SHARED` field; ranges are checked on construction (:func:`ldd_train.config.check_ranges`)."""
    listed = [(f, SHARED[f][0], SHARED[f][1]()) if isinstance(f, str) else f for f in fields]
    return make_dataclass(name, listed, namespace={"__module__": __name__, "__post_init__": check_ranges})


IdmConfig = training_config(
    "IdmConfig",
    ("dataset", str, _help("dataset with logged actions: a registry name, a dataset directory, an exported "
                           "Hub folder or a Hub repo id", default="")),
    ("out", str, _help("run directory (default runs/idm-<dataset name>)", default="")),
    ("model", str, _help("encoder: nethack | grid_text | text (default: chosen from the dataset's fields)",
                         default="")),
    ("model_args", dict, _help("encoder settings, KEY=VALUE (recurrent=false is implied)",
                               default_factory=dict)),
    ("head_args", dict, _help("pair head settings, KEY=VALUE (hidden, channels)", default_factory=dict)),
    ("drop", list, _help("fields to remove from the model's input, comma-separated", default_factory=list)),
    ("n_actions", int, _help("number of actions (0: the dataset's largest logged action + 1)", default=0,
                             low=0)),
    "steps", "batch_size",
    ("seq_len", int, _help("steps per window (seq_len - 1 transitions)", default=8, low=2)),
    *OPTIMISATION,
    ("eval_split", str, _help("held-out split (the rule of ldd-train pretrain)", default="")),
    "holdout",
    ("eval_every", int, _help("steps between held-out evaluations (0 = only at the end)", default=0, low=0)),
    ("eval_episodes", int, _help("held-out episodes scored by the evaluations on the way (the final one "
                                 "scores every held-out transition)", default=64, low=1)),
    *RUN_CONTROL,
)


BcConfig = training_config(
    "BcConfig",
    ("dataset", str, _help("dataset: a registry name, a dataset directory, an exported Hub folder or a Hub "
                           "repo id",
                           default="")),
    ("labels", str, _help("label set to clone (ldd-data label --name); default: the dataset's logged actions",
                          default="")),
    ("out", str, _help("run directory (default runs/bc-<dataset name>)", default="")),
    ("model", str, _help("encoder: nethack | grid_text | text (default: chosen from the dataset's fields)",
                         default="")),
    ("model_args", dict, _help("encoder settings, KEY=VALUE", default_factory=dict)),
    ("drop", list, _help("fields to remove from the agent's input, comma-separated", default_factory=list)),
    ("n_actions", int, _help("number of actions (0: the environment's with --env, else the label set's or "
                             "the dataset's largest action + 1)", default=0, low=0)),
    ("min_confidence", float, _help("clone only pseudo-actions at least this probable", default=0.0, low=0,
                                    high=1)),
    "steps", "batch_size",
    ("seq_len", int, _help("steps per window (the agent's state starts from zero at each window)", default=8,
                           low=1)),
    *OPTIMISATION,
    ("eval_split", str, _help("held-out split of the dataset (the rule of ldd-train pretrain)", default="")),
    "holdout",
    ("eval_batches", int, _help("held-out batches scored for action accuracy at the end", default=16,
                                low=0)),
    ("env", str, _help("environment to play the clone in at the end (win rate), e.g. two-exits-v0",
                       default="")),
    ("env_split", str, _help("environment split it plays", default="test")),
    ("env_episodes", int, _help("held-out environment episodes (fixed seeds)", default=200, low=1)),
    ("env_args", dict, _help("environment arguments, KEY=VALUE (JSON values)", default_factory=dict)),
    *RUN_CONTROL,
)
