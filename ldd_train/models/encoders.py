"""The encoder registry: ``ENCODERS`` maps a name to an encoder class, ``register_encoder`` adds one,
``build_encoder`` makes one from a ``fields`` dict of :class:`FieldInfo` and keyword settings, and
``default_encoder`` names the one that fits a dataset's fields."""
from __future__ import annotations

from typing import Any

from .base import Encoder, FieldInfo
from .emma import EmmaEncoder
from .grid_text import GridTextEncoder
from .nethack import NetHackEncoder
from .text import TextOnlyEncoder

ENCODERS: dict[str, type[Encoder]] = {}


def register_encoder(name: str, cls: type[Encoder]) -> None:
    ENCODERS[name] = cls


for _cls in (NetHackEncoder, GridTextEncoder, TextOnlyEncoder, EmmaEncoder):
    register_encoder(_cls.name, _cls)


def encoder_class(name: str) -> type[Encoder]:
    """The registered encoder class ``name`` (KeyError naming the known ones)."""
    if name not in ENCODERS:
        raise KeyError(f"unknown encoder {name!r}; known: {sorted(ENCODERS)}")
    return ENCODERS[name]


def build_encoder(name: str, fields: dict[str, FieldInfo], **settings: Any) -> Encoder:
    """A new encoder ``name`` for inputs described by ``fields`` (name -> :class:`FieldInfo`), with
    its keyword ``settings`` (e.g. ``hidden=128``), e.g. ``build_encoder(teacher.encoder_name,
    teacher.fields, **teacher.settings)`` for a student shaped like a teacher."""
    return encoder_class(name)(dict(fields), **settings)


def default_encoder(kinds: dict[str, str]) -> str:
    """The encoder for data with these fields (name -> kind)."""
    if "tty_chars" in kinds:
        return "nethack"
    if "grid" in kinds.values():
        return "grid_text"
    return "text"
