"""Policies loaded from a checkpoint: an exported program (``torch.export``), so no Python class is
needed to run it (TorchScript files are read too, for older exports).

Contract (what the RL loops export, and what anyone else can export too): ``forward`` takes the
environment's dense observation fields, by name, as tensors with a leading batch dimension of 1
(integer grids as int64, floats as float32) plus ``action_mask`` (bool ``[1, n_actions]``), and
returns logits ``[1, n_actions]``. The policy masks invalid actions and takes the arg-max, or samples
when ``sample=True``. The module's recurrent state, if any, is its own business (keep it inside).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .base import LddEnv, Policy


def _load(path: Path):
    import warnings

    import torch
    errors = []
    try:
        return torch.export.load(str(path)).module()
    except Exception as e:  # not an exported program: maybe TorchScript
        errors.append(f"torch.export: {type(e).__name__}: {e}")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            return torch.jit.load(str(path), map_location="cpu").eval()
    except Exception as e:
        errors.append(f"TorchScript: {type(e).__name__}: {e}")
    raise ValueError(f"{path}: not an exported policy ({'; '.join(e[:200] for e in errors)})")


class CheckpointPolicy(Policy):
    def __init__(self, path: str | Path, seed: int | None = None, sample: bool = False):
        import torch
        self.path = Path(path)
        if not self.path.is_file():
            raise ValueError(f"policy {path!r}: no such checkpoint file (expected torch.export.save output)")
        self.module = _load(self.path)
        self.name = f"checkpoint:{self.path.name}"
        self.sample = sample
        self.rng = np.random.default_rng(seed)
        self._torch = torch

    def reset(self, env: LddEnv, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self._names = [f.name for f in env.fields if f.dense]

    def act(self, obs: dict[str, Any], env: LddEnv) -> int:
        torch = self._torch
        inputs = {}
        for n in self._names:
            a = np.asarray(obs[n])
            t = torch.from_numpy(a.astype(np.float32 if a.dtype.kind == "f" else np.int64))
            inputs[n] = t.unsqueeze(0)
        mask = torch.from_numpy(np.asarray(obs["action_mask"], bool)).unsqueeze(0)
        with torch.no_grad():
            logits = self.module(inputs, mask)[0].double().numpy()
        logits = np.where(np.asarray(obs["action_mask"], bool), logits, -np.inf)
        if not self.sample:
            return int(np.argmax(logits))
        p = np.exp(logits - logits.max())
        return int(self.rng.choice(len(p), p=p / p.sum()))
