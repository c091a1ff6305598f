"""Encoders behind one interface, heads, and the dynamics model that pretraining trains.

``ENCODERS`` maps a name to an encoder class; ``register_encoder`` adds one. Every model is built
from a ``fields`` dict of :class:`FieldInfo` (what the data looks like) plus keyword settings, and
its ``spec()`` (name, settings, fields, target) is saved with each checkpoint so ``load_model``
rebuilds it without the dataset.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import nn

from .base import Core, Encoder, EncoderOutput, FieldInfo, TextEncoder
from .grid_text import GridTextEncoder
from .heads import CellDecoder, InverseDynamicsHead, PolicyHead, ValueHead
from .nethack import NetHackEncoder
from .text import TextOnlyEncoder

ENCODERS: dict[str, type[Encoder]] = {}


def register_encoder(name: str, cls: type[Encoder]) -> None:
    ENCODERS[name] = cls


for _cls in (NetHackEncoder, GridTextEncoder, TextOnlyEncoder):
    register_encoder(_cls.name, _cls)


def default_encoder(kinds: dict[str, str]) -> str:
    """The encoder for data with these fields (name -> kind)."""
    if "tty_chars" in kinds:
        return "nethack"
    if "grid" in kinds.values():
        return "grid_text"
    return "text"


def target_layout(info: FieldInfo) -> tuple[tuple[int, ...], int, int]:
    """(grid, depth, classes) of a prediction target: a grid of ids ``[H, W]`` / ``[H, W, C]``, or a
    text field's token positions ``[L]``."""
    if info.kind in ("text", "episode_text"):
        return tuple(info.shape), 1, info.vocab_size
    if len(info.shape) == 3:
        return tuple(info.shape[:2]), info.shape[2], info.classes
    return tuple(info.shape), 1, info.classes


class DynamicsModel(nn.Module):
    """``f_rep`` (the encoder) + ``f_delta`` (a per-cell decoder of the next observation)."""

    def __init__(self, encoder: str, fields: dict[str, FieldInfo], target: str, settings: dict | None = None,
                 head: dict | None = None):
        super().__init__()
        if encoder not in ENCODERS:
            raise KeyError(f"unknown encoder {encoder!r}; known: {sorted(ENCODERS)}")
        if target not in fields:
            raise KeyError(f"target field {target!r} is not among the model's fields {list(fields)}")
        self.encoder_name, self.fields, self.target = encoder, dict(fields), target
        self.settings, self.head_settings = dict(settings or {}), dict(head or {})
        self.encoder = ENCODERS[encoder](self.fields, **self.settings)
        info = self.fields[target]
        self.grid, self.depth, self.classes = target_layout(info)
        self.has_depth = info.kind == "grid" and len(info.shape) == 3   # [H, W, C] targets keep C
        cell_dim = self.encoder.cell_dim
        self.dynamics = CellDecoder(self.encoder.rep_dim, cell_dim, self.grid, self.depth, self.classes,
                                    **self.head_settings)

    @property
    def inputs(self) -> tuple[str, ...]:
        return self.encoder.inputs

    def spec(self) -> dict:
        return {"encoder": self.encoder_name, "settings": self.settings, "head": self.head_settings,
                "target": self.target, "fields": {n: f.to_dict() for n, f in self.fields.items()}}

    @classmethod
    def from_spec(cls, spec: dict) -> "DynamicsModel":
        fields = {n: FieldInfo.from_dict(d) for n, d in spec["fields"].items()}
        return cls(spec["encoder"], fields, spec["target"], spec.get("settings"), spec.get("head"))

    def initial_state(self, batch_size: int, device=None):
        return self.encoder.initial_state(batch_size, device)

    def forward(self, obs: dict, state=None, done=None, last: int = 0):
        """Encode ``obs`` ([B, T, ...]) and predict the next observation for each step (only the last
        ``last`` steps when ``last > 0``: the core still reads the whole window). Returns logits
        ``[B, T', *target shape, classes]`` and the :class:`EncoderOutput`."""
        out = self.encoder(obs, state, done)
        rep, cells = out.rep, out.cells
        current = self.encoder.copy_source(obs, self.target)
        if last:
            rep = rep[:, -last:]
            cells = cells[:, -last:] if cells is not None else None
            current = current[:, -last:] if current is not None else None
        B, T = rep.shape[:2]
        if current is not None:
            current = current.flatten(0, 1)
            current = current.unsqueeze(-1) if not self.has_depth else current
        logits = self.dynamics(rep.flatten(0, 1), cells.flatten(0, 1) if cells is not None else None,
                               current)
        if not self.has_depth:
            logits = logits.squeeze(-2)
        return logits.view(B, T, *logits.shape[1:]), out

    def parameter_counts(self) -> dict[str, int]:
        count = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
        return {"encoder": count(self.encoder), "dynamics_head": count(self.dynamics), "total": count(self)}


TEACHER_VERSION = 1


def save_teacher(model: DynamicsModel, path: str | Path, extra: dict | None = None) -> None:
    """The teacher file the RL phase loads: model spec + weights (a plain state dict, no pickled
    classes), written atomically."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"version": TEACHER_VERSION, "spec": model.spec(), "state_dict": model.state_dict(),
                "extra": extra or {}}, tmp)
    tmp.replace(path)


def load_teacher(path: str | Path, map_location: Any = "cpu") -> tuple[DynamicsModel, dict]:
    """(model, extra) from a teacher file: extra holds the training config, the final held-out
    metrics and the vocabularies (``extra["vocabs"][field]``, ``Vocab.to_json`` form)."""
    blob = torch.load(Path(path), map_location=map_location, weights_only=True)
    if "spec" not in blob:
        raise ValueError(f"{path}: not an ldd teacher file")
    model = DynamicsModel.from_spec(blob["spec"])
    model.load_state_dict(blob["state_dict"])
    return model, blob.get("extra", {})


def load_model(path: str | Path, map_location: Any = "cpu") -> DynamicsModel:
    """A :class:`DynamicsModel` from a teacher file or a pretraining checkpoint directory."""
    path = Path(path)
    checkpoint = path.is_dir()
    if checkpoint:  # a checkpoint also holds RNG and data-cursor states (numpy objects)
        path = path / "state.pt"
    blob = torch.load(path, map_location=map_location, weights_only=not checkpoint)
    if blob.get("version") != TEACHER_VERSION and "spec" not in blob:
        raise ValueError(f"{path}: not an ldd model file")
    model = DynamicsModel.from_spec(blob["spec"])
    model.load_state_dict(blob["state_dict"] if "state_dict" in blob else blob["model"])
    return model


__all__ = ["ENCODERS", "register_encoder", "default_encoder", "DynamicsModel", "Encoder", "EncoderOutput",
           "FieldInfo", "Core", "TextEncoder", "CellDecoder", "PolicyHead", "ValueHead", "InverseDynamicsHead",
           "NetHackEncoder", "GridTextEncoder", "TextOnlyEncoder", "save_teacher", "load_model", "load_teacher", "target_layout"]
