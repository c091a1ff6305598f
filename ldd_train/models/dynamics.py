"""The dynamics model pretraining trains: ``f_rep`` (an encoder of the registry) + ``f_delta`` (a
per-cell decoder of the next observation). Its ``spec()`` (encoder name, settings, fields, target)
is saved with each checkpoint and teacher file, so ``from_spec`` rebuilds it without the dataset.

Two decoders (``--head-args decoder=``): ``copy`` adds a learned per-class bonus to the current id's
logit; ``gate`` (the NetHack default) mixes "the cell keeps its id" with probability sigmoid(k) and
"it changes to y" with (1 - sigmoid(k)) softmax(z)_y, k and z both read from the cell's features.
Why the gate: the copy bonus starts at log K + 2 = 7.5 and Adam moves it by about the learning rate
per step, so after 80 steps at 2e-3 it had moved by < 0.05 (the '@' class: 7.545 -> 7.503) and no map
cell ever left copying; a keep logit computed per cell can fall on the cells that do change (the
hero's and the pet's old squares, an overlay being closed) within tens of steps.
"""
from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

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


class GatedCellDecoder(nn.Module):
    """Per cell: a keep logit ``k`` and change logits ``z`` over the other ids, both from the cell's
    hidden features (a :class:`CellDecoder`'s MLP): ``p(current) = sigmoid(k)``, ``p(y) = (1 -
    sigmoid(k)) softmax(z without current)_y`` for every other ``y``; where the current id is unknown
    (-1, a hidden row) ``p = softmax(z)``. ``forward`` returns these log-probabilities (normalised, so
    the cross-entropy and the arg-max read them as logits); ``scores`` gives the same per-cell
    negative log-likelihood and arg-max while computing ``z`` only where it is needed (the cells that
    change, are unknown or lean to a change): 2-3x faster to train than the dense head, whose 256-way
    output at all 1,920 cells is most of a NetHack step's time. ``keep``: the initial keep
    probability (the untrained decoder copies, as the copy decoder does)."""

    def __init__(self, rep_dim: int, cell_dim: int, grid: tuple[int, ...], depth: int, classes: int,
                 hidden: int = 64, keep: float = 0.99, **settings):
        super().__init__()
        self.classes, self.depth = classes, depth
        self.base = CellDecoder(rep_dim, cell_dim, grid, depth, classes, hidden=hidden, copy_prior=False,
                                **settings)
        self.keep = nn.Linear(hidden, depth)
        nn.init.constant_(self.keep.bias, math.log(keep / (1 - keep)))

    def _change(self, h: torch.Tensor, current: torch.Tensor, known: torch.Tensor) -> torch.Tensor:
        """log softmax of the change logits at hidden features ``h [..., H]``, the current id
        (``current [..., depth]``) excluded where it is known: ``[..., depth, classes]``."""
        z = self.base.mlp[-1](h).view(*h.shape[:-1], self.depth, self.classes).float()
        idx = current.clamp(0, self.classes - 1).long().unsqueeze(-1)
        z = z.scatter(-1, idx, torch.where(known.unsqueeze(-1), -math.inf, z.gather(-1, idx)))
        return F.log_softmax(z, -1)

    def forward(self, rep: torch.Tensor, cells: torch.Tensor | None,
                current: torch.Tensor | None = None) -> torch.Tensor:
        h = self.base.mlp[:-1](self.base.features(rep, cells))                # [N, *grid, H]
        if current is None:
            current = torch.full((*h.shape[:-1], self.depth), -1, device=h.device)
        k = self.keep(h).float()                                               # [N, *grid, depth]
        known = (current >= 0) & (current < self.classes)
        lp = self._change(h, current, known) + torch.where(known, F.logsigmoid(-k), 0.0).unsqueeze(-1)
        idx = current.clamp(0, self.classes - 1).long().unsqueeze(-1)
        return lp.scatter(-1, idx, torch.where(known.unsqueeze(-1), F.logsigmoid(k).unsqueeze(-1),
                                               lp.gather(-1, idx)))

    def scores(self, rep: torch.Tensor, cells: torch.Tensor | None, current: torch.Tensor,
               target: torch.Tensor, counted: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(negative log-likelihood, arg-max id) per cell ``[N, *grid]`` of a depth-1 target, equal to
        what ``forward`` gives (0 and the current id on cells not ``counted``)."""
        h = self.base.mlp[:-1](self.base.features(rep, cells))
        cur, k = current[..., 0].long(), self.keep(h)[..., 0].float()
        known = (cur >= 0) & (cur < self.classes)
        target = target.long().clamp(0, self.classes - 1)
        kept = known & (target == cur)
        nll = torch.where(kept & counted, -F.logsigmoid(k), 0.0)
        pred = cur.clamp(0, self.classes - 1)
        where = (counted & (~kept | (k <= 0))).nonzero(as_tuple=True)  # where z is needed: few cells
        if where[0].numel():
            ks, known_s, cur_s, tgt_s = k[where], known[where], cur[where], target[where]
            lp = self._change(h[where], cur_s.unsqueeze(-1), known_s.unsqueeze(-1))[:, 0]   # [S, K]
            lp = lp + torch.where(known_s, F.logsigmoid(-ks), 0.0).unsqueeze(-1)
            keep_s = torch.where(known_s, F.logsigmoid(ks), -math.inf)
            nll = nll.index_put(where, torch.where(kept[where], -keep_s,
                                                   -lp.gather(-1, tgt_s.unsqueeze(-1))[:, 0]))
            best, best_id = lp.max(-1)
            pred = pred.index_put(where, torch.where(keep_s >= best, cur_s, best_id))
        return nll, pred


DECODERS = {"copy": CellDecoder, "gate": GatedCellDecoder}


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
        head = dict(self.head_settings)
        kind = head.pop("decoder", getattr(self.encoder, "decoder", "copy"))
        if kind not in DECODERS:
            raise ValueError(f"decoder {kind!r}: one of {', '.join(DECODERS)}")
        self.head_settings["decoder"] = kind   # the spec says which, so a file rebuilds what it holds
        self.dynamics = DECODERS[kind](self.encoder.rep_dim, cell_dim, self.grid, self.depth, self.classes,
                                       **head)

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
        head = {"decoder": "copy", **(spec.get("head") or {})}   # files from before the gate: copy
        return cls(spec["encoder"], fields, spec["target"], spec.get("settings"), head)

    def initial_state(self, batch_size: int, device=None):
        return self.encoder.initial_state(batch_size, device)

    @property
    def scores_sparsely(self) -> bool:
        """Whether training may score with :meth:`GatedCellDecoder.scores` (``forward(target=...)``):
        a gated, depth-1 target that the encoder reads, since the sparse path starts from the current ids
        (``copy_source``; without them ``forward`` gives logits, and ``evaluation.batch_terms`` must take
        the dense path)."""
        return isinstance(self.dynamics, GatedCellDecoder) and not self.has_depth and \
            self.target in self.inputs

    def forward(self, obs: dict, state=None, done=None, last: int = 0, target=None, counted=None):
        """Encode ``obs`` ([B, T, ...]) and predict the next observation for each step (only the last
        ``last`` steps when ``last > 0``: the core still reads the whole window). Returns logits
        ``[B, T', *target shape, classes]`` and the :class:`EncoderOutput`; given the next ids
        ``target`` and the cells that count (``counted``, both ``[B, T', *target shape]``) where
        :attr:`scores_sparsely`, returns ``((nll, arg-max ids), out)`` instead, per cell."""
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
        cells = cells.flatten(0, 1) if cells is not None else None
        if target is not None and current is not None and self.scores_sparsely:
            nll, pred = self.dynamics.scores(rep.flatten(0, 1), cells, current, target.flatten(0, 1),
                                             counted.flatten(0, 1))
            return (nll.view(B, T, *nll.shape[1:]), pred.view(B, T, *pred.shape[1:])), out
        logits = self.dynamics(rep.flatten(0, 1), cells, current)
        if not self.has_depth:
            logits = logits.squeeze(-2)
        return logits.view(B, T, *logits.shape[1:]), out

    def parameter_counts(self) -> dict[str, int]:
        def count(m: nn.Module) -> int:
            return sum(p.numel() for p in m.parameters())
        return {"encoder": count(self.encoder), "dynamics_head": count(self.dynamics), "total": count(self)}
