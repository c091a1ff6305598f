"""The declared on-disk schema of an ldd dataset (format version in FORMAT_VERSION).

docs/format.md is the prose version of this module; change both together and bump the version.
"""
from __future__ import annotations

import re
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import pyarrow as pa

FORMAT_VERSION = "1.4"  # what a dataset written at the defaults records (blosc chunks)
# Readers accept any dataset whose major version they know. Minor versions add what an older
# reader of the same major still reads (perhaps more slowly): 1.1 added lz4 chunks ("numcodecs.lz4",
# which a 1.0 reader hands to zarr-python); 1.0 datasets (zstd only) stay as they are.
SUPPORTED_MAJOR = 1
LZ4_SINCE = "1.1"
# 1.2 added list columns (dtype "list<T>", a variable-length list of numbers per step: every key
# pressed on a frame, their times). Only a dataset that declares one is written as 1.2; a 1.1
# reader stops at its field spec, naming the dtype.
LISTS_SINCE = "1.2"
# 1.3 added label sets: labels/NAME/ beside the shards, with its own labels.json (format/labels.py,
# docs/labels.md). The dataset's manifest is not changed by one; a reader before 1.3 ignores the folder.
LABELS_SINCE = "1.3"
# 1.4 added blosc chunks (the Zarr v3 core "blosc" codec around LZ4, the new default): a reader
# before 1.4 hands them to zarr-python, which reads them, more slowly. Recorded once a blosc shard
# is committed; zstd-only datasets keep their version.
BLOSC_SINCE = "1.4"
CODEC_SINCE = {"lz4": LZ4_SINCE, "blosc": BLOSC_SINCE}  # the version a shard of that codec needs


def version_tuple(v: str) -> tuple[int, ...]:
    """"1.10" -> (1, 10), to compare format versions."""
    return tuple(int(x) for x in str(v).split("."))

KINDS = ("grid", "text", "scalar", "action")
NUMERIC_DTYPES = ("bool", "uint8", "int8", "uint16", "int16", "uint32", "int32", "int64",
                  "float16", "float32", "float64")
LIST_DTYPES = tuple(f"list<{d}>" for d in NUMERIC_DTYPES)
DTYPES = NUMERIC_DTYPES + ("string",) + LIST_DTYPES

# Step-table columns every dataset has, whatever its fields.
STEP_RESERVED = ("episode_id", "t", "action_source", "reward", "done", "timestamp")
# Episode-level language fields (nullable strings).
EPISODE_LANGUAGE = ("task", "instruction", "manual", "goal")
EPISODE_PROVENANCE = ("source_path", "source_sha256", "converter", "converter_version", "licence")

ACTION_SOURCE_RE = re.compile(r"^(none|logged|pseudo:[^\s]+)$")
FIELD_NAME_RE = re.compile(r"^[a-z][a-z0-9_]*$")
# A split name is also a folder name (exports, Hub configs): letters, digits and _ only, so no name
# reaches outside the folder it names ("../x", "/x", "a/b").
SPLIT_RE = re.compile(r"^[A-Za-z0-9_]+$")


def split_problem(split: object) -> str | None:
    """Why ``split`` is not a valid split name, or None (the one rule: writer, reader, validate, export)."""
    if not isinstance(split, str) or not SPLIT_RE.match(split):
        return f"split {split!r} is not a valid split name (letters, digits and _ only)"
    return None


class SchemaError(ValueError):
    """A field spec or a value that does not fit the declared schema."""


@dataclass(frozen=True)
class FieldSpec:
    """One per-step field.

    Fields with a non-empty ``shape`` are dense arrays stored in Zarr; fields with shape ``()``
    (text, scalars, the action) are columns of the step tables.
    """

    name: str
    dtype: str
    shape: tuple[int, ...] = ()
    kind: str = "grid"
    description: str = ""

    def __post_init__(self):
        object.__setattr__(self, "shape", tuple(int(s) for s in self.shape))
        if not FIELD_NAME_RE.match(self.name):
            raise SchemaError(f"field name {self.name!r}: use lower-case letters, digits and _")
        if self.name in STEP_RESERVED:
            raise SchemaError(f"field name {self.name!r} is a reserved step column")
        if self.dtype not in DTYPES:
            raise SchemaError(f"field {self.name!r}: dtype {self.dtype!r} not in {DTYPES}")
        if self.kind not in KINDS:
            raise SchemaError(f"field {self.name!r}: kind {self.kind!r} not in {KINDS}")
        if self.kind == "text" and (self.dtype != "string" or self.shape):
            raise SchemaError(f"text field {self.name!r} must be a scalar string")
        if self.dtype == "string" and self.shape:
            raise SchemaError(f"field {self.name!r}: string fields cannot have a shape")
        if any(s <= 0 for s in self.shape):
            raise SchemaError(f"field {self.name!r}: shape {self.shape} must be positive")
        if self.list_of and (self.shape or self.kind not in ("scalar", "grid")):
            raise SchemaError(f"list field {self.name!r} must be a column (no shape) of kind scalar or grid")

    @property
    def list_of(self) -> str | None:
        """The element dtype of a list column ("list<uint8>" -> "uint8"), else None."""
        return self.dtype[5:-1] if self.dtype.startswith("list<") else None

    @property
    def dense(self) -> bool:
        """True when stored in the Zarr arrays rather than the step tables."""
        return bool(self.shape)

    @property
    def np_dtype(self) -> np.dtype:
        return np.dtype(object) if self.dtype == "string" or self.list_of else np.dtype(self.dtype)

    @property
    def arrow_type(self) -> pa.DataType:
        if self.list_of:
            return pa.list_(pa.from_numpy_dtype(np.dtype(self.list_of)))
        return pa.string() if self.dtype == "string" else pa.from_numpy_dtype(np.dtype(self.dtype))

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["shape"] = list(self.shape)
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> FieldSpec:
        return cls(name=d["name"], dtype=d["dtype"], shape=tuple(d.get("shape", ())),
                   kind=d.get("kind", "grid"), description=d.get("description", ""))


ACTION_DEFAULT = FieldSpec("action", "int64", (), "action",
                           "logged or inferred action; null in action-free data")


def normalise_fields(fields) -> list[FieldSpec]:
    """Validate a list of field specs and add the default action field when none is declared."""
    specs = [f if isinstance(f, FieldSpec) else FieldSpec.from_json(f) for f in fields]
    names = [f.name for f in specs]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise SchemaError(f"duplicate field names: {sorted(dup)}")
    actions = [f for f in specs if f.kind == "action"]
    if len(actions) > 1:
        raise SchemaError("at most one field of kind 'action'")
    if actions and (actions[0].name != "action" or actions[0].dense):
        raise SchemaError("the action field must be called 'action' and be a scalar column")
    if not actions:
        if "action" in names:
            raise SchemaError("a field called 'action' must have kind 'action'")
        specs.append(ACTION_DEFAULT)
    return specs


def fields_version(fields: list[FieldSpec]) -> str:
    """The format version a new dataset with these fields is written as (the least that reads it)."""
    lists = any(f.list_of for f in fields)
    return max(FORMAT_VERSION, LISTS_SINCE if lists else FORMAT_VERSION, key=version_tuple)


def step_schema(fields: list[FieldSpec]) -> pa.Schema:
    cols = [pa.field("episode_id", pa.int64(), nullable=False), pa.field("t", pa.int64(), nullable=False)]
    cols += [pa.field(f.name, f.arrow_type) for f in fields if not f.dense]
    cols += [pa.field("action_source", pa.string(), nullable=False), pa.field("reward", pa.float32()),
             pa.field("done", pa.bool_(), nullable=False), pa.field("timestamp", pa.float64())]
    return pa.schema(cols)


def episode_schema() -> pa.Schema:
    cols = [pa.field("episode_id", pa.int64(), nullable=False),
            pa.field("split", pa.string(), nullable=False),
            pa.field("source", pa.string(), nullable=False), pa.field("length", pa.int64(), nullable=False),
            pa.field("offset", pa.int64(), nullable=False)]
    cols += [pa.field(n, pa.string()) for n in EPISODE_LANGUAGE]
    cols += [pa.field("won", pa.bool_()), pa.field("score", pa.float64()), pa.field("death", pa.string())]
    cols += [pa.field(n, pa.string()) for n in EPISODE_PROVENANCE]
    cols += [pa.field("metadata", pa.string())]
    return pa.schema(cols)


@dataclass
class Provenance:
    """Where an episode came from: enough to find and re-convert the original."""

    source_path: str | None = None
    source_sha256: str | None = None
    converter: str | None = None
    converter_version: str | None = None
    licence: str | None = None


@dataclass
class Episode:
    """The one in-memory shape every source produces.

    ``steps`` maps field names (and optionally ``action_source``, ``reward``, ``timestamp``) to
    per-step values: numpy arrays ``[T, *shape]`` for dense fields, sequences of length T otherwise.
    """

    steps: dict[str, Any]
    source: str
    split: str = "train"
    task: str | None = None
    instruction: str | None = None
    manual: str | None = None
    goal: str | None = None
    won: bool | None = None
    score: float | None = None
    death: str | None = None
    provenance: Provenance = field(default_factory=Provenance)
    metadata: dict[str, Any] = field(default_factory=dict)

    def header(self) -> dict[str, Any]:
        """Episode-level values, without the steps."""
        return {"source": self.source, "split": self.split, "task": self.task,
                "instruction": self.instruction, "manual": self.manual, "goal": self.goal,
                "won": self.won, "score": self.score, "death": self.death,
                "provenance": self.provenance, "metadata": self.metadata}
