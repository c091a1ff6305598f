"""Encoders behind one interface, heads, and the dynamics model that pretraining trains.

``ENCODERS`` maps a name to an encoder class; ``register_encoder`` adds one and ``build_encoder``
makes one by name (``encoders.py``). Every model is built from a ``fields`` dict of
:class:`FieldInfo` (what the data looks like) plus keyword settings; the :class:`DynamicsModel`
(``dynamics.py``) saves its ``spec()`` (name, settings, fields, target) with each checkpoint and
teacher file (``teacher.py``), so ``load_model`` / ``load_teacher`` rebuild it without the dataset.
"""
from .base import Core, Encoder, EncoderOutput, FieldInfo, TextEncoder
from .dynamics import DynamicsModel, target_layout
from .encoders import ENCODERS, build_encoder, default_encoder, encoder_class, register_encoder
from .grid_text import GridTextEncoder
from .heads import CellDecoder, InverseDynamicsHead, PolicyHead, ValueHead
from .nethack import NetHackEncoder
from .teacher import TEACHER_VERSION, load_model, load_teacher, save_teacher
from .text import TextOnlyEncoder

__all__ = [
           "ENCODERS",
           "TEACHER_VERSION",
           "CellDecoder",
           "Core",
           "DynamicsModel",
           "Encoder",
           "EncoderOutput",
           "FieldInfo",
           "GridTextEncoder",
           "InverseDynamicsHead",
           "NetHackEncoder",
           "PolicyHead",
           "TextEncoder",
           "TextOnlyEncoder",
           "ValueHead",
           "build_encoder",
           "default_encoder",
           "encoder_class",
           "load_model",
           "load_teacher",
           "register_encoder",
           "save_teacher",
           "target_layout",
]
