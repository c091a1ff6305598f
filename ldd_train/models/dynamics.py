"""The dynamics model pretraining trains: ``f_rep`` (an encoder of the registry) + ``f_delta`` (a
per-cell decoder of the next observation). Its ``spec()`` (encoder name, settings, fields, target)
is saved with each checkpoint and teacher file, so ``from_spec`` rebuilds it without the dataset."""
from __future__ import annotations

from torch import nn

from .base import FieldInfo
from .encoders import build_encoder, encoder_class
from .heads import CellDecoder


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
        encoder_class(encoder)  # an unknown name fails first, naming the known ones
        if target not in fields:
            raise KeyError(f"target field {target!r} is not among the model's fields {list(fields)}")
        self.encoder_name, self.fields, self.target = encoder, dict(fields), target
        self.settings, self.head_settings = dict(settings or {}), dict(head or {})
        self.encoder = build_encoder(encoder, self.fields, **self.settings)
        info = self.fields[target]
        self.grid, self.depth, self.classes = target_layout(info)
        self.has_depth = info.kind == "grid" and len(info.shape) == 3   # [H, W, C] targets keep C
        cell_dim = self.encoder.cell_dim
        self.dynamics = CellDecoder(self.encoder.rep_dim, cell_dim, self.grid, self.depth, self.classes,
                                    **self.head_settings)

    @property
    def inputs(self) -> tuple[str, ...]:
        return self.encoder.inputs

    def regions(self) -> dict:
        """name -> boolean cell mask of the target's screen regions, where the encoder names them (a
        NetHack screen: ``map``, ``message``, ``status``); {} otherwise. Scores are reported per region."""
        named = getattr(self.encoder, "regions", None)
        return named(self.target) if named is not None else {}

    def spec(self) -> dict:
        return {"encoder": self.encoder_name, "settings": self.settings, "head": self.head_settings,
                "target": self.target, "fields": {n: f.to_dict() for n, f in self.fields.items()}}

    @classmethod
    def from_spec(cls, spec: dict) -> DynamicsModel:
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
        def count(m: nn.Module) -> int:
            return sum(p.numel() for p in m.parameters())
        return {"encoder": count(self.encoder), "dynamics_head": count(self.dynamics), "total": count(self)}
