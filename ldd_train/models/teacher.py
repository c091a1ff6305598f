"""The teacher file the RL phase loads (``RUN_DIR/teacher.pt``): the dynamics model's spec and
weights plus ``extra`` (training config, final held-out metrics, vocabularies), all plain data,
written atomically and read with ``weights_only=True`` (``runs.load_plain``). A pretraining
checkpoint directory (``checkpoints/<step>``) loads the same way."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from ..runs import UnsafeFileError, load_plain
from .dynamics import DynamicsModel

TEACHER_VERSION = 1


def save_teacher(model: DynamicsModel, path: str | Path, extra: dict | None = None) -> None:
    """The teacher file: model spec + weights (a plain state dict, no pickled classes), written
    atomically."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"version": TEACHER_VERSION, "spec": model.spec(), "state_dict": model.state_dict(),
                "extra": extra or {}}, tmp)
    tmp.replace(path)


def load_teacher(path: str | Path, map_location: Any = "cpu") -> tuple[DynamicsModel, dict]:
    """(model, extra) from a teacher file or a pretraining checkpoint (its directory or its
    ``state.pt``). ``extra`` holds the training config, the held-out metrics (teacher files) and the
    vocabularies (``extra["vocabs"][field]``, ``Vocab.to_json`` form); a checkpoint gives its config,
    step and vocabularies."""
    path = Path(path)
    if path.is_dir():
        path = path / "state.pt"
    blob = load_plain(path, map_location, what="model")
    if not isinstance(blob, dict) or "spec" not in blob or not ("state_dict" in blob or "model" in blob):
        raise UnsafeFileError(f"{path}: not an ldd teacher file or pretraining checkpoint")
    try:
        model = DynamicsModel.from_spec(blob["spec"])
        model.load_state_dict(blob["state_dict"] if "state_dict" in blob else blob["model"])
    except (KeyError, TypeError, RuntimeError) as e:  # a spec or weights that do not fit together
        raise UnsafeFileError(f"{path}: not a usable ldd model ({type(e).__name__}: "
                              f"{str(e).splitlines()[0][:160] if str(e) else ''})") from None
    if "state_dict" in blob:
        return model, blob.get("extra", {})
    return model, {"config": blob.get("config", {}), "steps": blob.get("step"),
                   "vocabs": blob.get("vocabs", {})}


def load_model(path: str | Path, map_location: Any = "cpu") -> DynamicsModel:
    """A :class:`DynamicsModel` from a teacher file or a pretraining checkpoint directory."""
    return load_teacher(path, map_location)[0]
