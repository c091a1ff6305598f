"""The VAE baseline's model (World Models' V, as the paper's ``vae`` method): the policy's encoder (a
registry encoder, ``f_rep``), a Gaussian latent ``z`` from ``rep``, and a per-cell decoder that
reconstructs the *current* observation from ``z`` alone (no per-cell skip from the encoder and no
copy prior, so everything passes through the KL-regularised bottleneck).

``teacher()`` is the :class:`DynamicsModel` of the same encoder (weights copied; its next-step head
untrained), the shape every ``ldd-train rl`` teacher has, so ``rl --init`` / ``--teacher`` take the
VAE's encoder as they take a dynamics teacher's.
"""
from __future__ import annotations

import torch
from torch import nn

from .base import FieldInfo
from .dynamics import DynamicsModel, target_layout
from .encoders import build_encoder, encoder_class
from .heads import CellDecoder

VAE_VERSION = 1
DECODER_KEYS = ("hidden", "coarse", "stride")


class VaeModel(nn.Module):
    """``head``: ``latent`` (size of z, 32), ``beta`` (KL weight, 1.0), ``kl_warmup`` (steps over which the
    KL weight rises linearly from 0 to ``beta``, against the posterior collapse a decoder that learns
    the marginal first falls into; default: a quarter of the run), and the decoder's ``hidden``,
    ``coarse`` and ``stride`` (default 1: one coarse cell per grid cell, the decoder's only input)."""

    def __init__(self, encoder: str, fields: dict[str, FieldInfo], target: str, settings: dict | None = None,
                 head: dict | None = None):
        super().__init__()
        encoder_class(encoder)
        if target not in fields:
            raise KeyError(f"target field {target!r} is not among the model's fields {list(fields)}")
        self.encoder_name, self.fields, self.target = encoder, dict(fields), target
        self.settings, self.head_settings = dict(settings or {}), dict(head or {})
        unknown = set(self.head_settings) - {"latent", "beta", "kl_warmup", *DECODER_KEYS}
        if unknown:
            raise TypeError(f"unknown VAE head settings {sorted(unknown)} (latent, beta, kl_warmup, "
                            f"{', '.join(DECODER_KEYS)})")
        self.latent = int(self.head_settings.get("latent", 32))
        self.beta = float(self.head_settings.get("beta", 1.0))
        self.kl_warmup = self.head_settings.get("kl_warmup")
        self.encoder = build_encoder(encoder, self.fields, **self.settings)
        info = self.fields[target]
        self.grid, self.depth, self.classes = target_layout(info)
        self.has_depth = info.kind == "grid" and len(info.shape) == 3
        self.to_latent = nn.Linear(self.encoder.rep_dim, 2 * self.latent)
        with torch.no_grad():  # small posterior noise at first, so the decoder learns to read z before
            self.to_latent.bias[self.latent:].fill_(-5.0)  # the KL term (warming up) asks it to be N(0, I)
        dec = {"stride": 1, **{k: self.head_settings[k] for k in DECODER_KEYS if k in self.head_settings}}
        self.decoder = CellDecoder(self.latent, 0, self.grid, self.depth, self.classes, copy_prior=False,
                                   **dec)

    def beta_at(self, step: int, steps: int) -> float:
        """The KL weight at optimiser step ``step`` of ``steps``."""
        warm = int(self.kl_warmup) if self.kl_warmup is not None else steps // 4
        return self.beta * min(1.0, step / warm) if warm > 0 else self.beta

    @property
    def inputs(self) -> tuple[str, ...]:
        return self.encoder.inputs

    def spec(self) -> dict:
        return {"version": VAE_VERSION, "kind": "vae", "encoder": self.encoder_name,
                "settings": self.settings,
                "head": self.head_settings, "target": self.target,
                "fields": {n: f.to_dict() for n, f in self.fields.items()}}

    @classmethod
    def from_spec(cls, spec: dict) -> VaeModel:
        fields = {n: FieldInfo.from_dict(d) for n, d in spec["fields"].items()}
        return cls(spec["encoder"], fields, spec["target"], spec.get("settings"), spec.get("head"))

    def forward(self, obs: dict, state=None, done=None, sample: bool = True):
        """(logits ``[B, T, *target, classes]`` of each step's own target, mu, logvar ``[B, T, latent]``);
        ``sample=False`` decodes the mean (evaluation)."""
        out = self.encoder(obs, state, done)
        mu, logvar = self.to_latent(out.rep).chunk(2, -1)
        logvar = logvar.clamp(-10.0, 10.0)
        z = mu + torch.randn_like(mu) * (0.5 * logvar).exp() if sample else mu
        B, T = z.shape[:2]
        logits = self.decoder(z.flatten(0, 1), None, None)
        if not self.has_depth:
            logits = logits.squeeze(-2)
        return logits.view(B, T, *logits.shape[1:]), mu, logvar

    def teacher(self) -> DynamicsModel:
        """A dynamics model with this encoder (weights copied): what a teacher file holds."""
        model = DynamicsModel(self.encoder_name, self.fields, self.target, self.settings)
        model.encoder.load_state_dict(self.encoder.state_dict())
        return model
