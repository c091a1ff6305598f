"""Step batches: what ``EpisodeHandle.append`` is given, checked against the fields and turned
into what a shard is written from. Split from the writer: this is the schema check of incoming
steps (every error names the episode), and it keeps no state.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from .schema import ACTION_SOURCE_RE, FieldSpec, SchemaError


def step_batch(steps: dict[str, Any], episode_id: int, t0: int, fields: list[FieldSpec]) -> dict[str, Any]:
    """Steps ``t0 ..`` of episode ``episode_id`` as given to ``EpisodeHandle.append``, checked
    against ``fields`` and converted: dense fields as contiguous numpy, columns as Arrow, plus
    the reserved columns, ``_n`` (steps) and ``_bytes`` (what it adds to the shard)."""
    spec = {f.name: f for f in fields}
    unknown = set(steps) - set(spec) - {"action_source", "reward", "timestamp"}
    if unknown:
        raise SchemaError(f"episode {episode_id}: unknown step fields {sorted(unknown)}")
    # action_source may be one string for the whole batch
    lengths = {k: len(v) for k, v in steps.items() if not (k == "action_source" and isinstance(v, str))}
    if not lengths or len(set(lengths.values())) != 1:
        raise SchemaError(f"episode {episode_id}: step fields need one common length, got {lengths}")
    n = next(iter(lengths.values()))
    batch: dict[str, Any] = {}
    nbytes = 0
    for f in (f for f in fields if f.dense):
        if f.name not in steps:
            raise SchemaError(f"episode {episode_id}: missing dense field {f.name!r}")
        a = np.asarray(steps[f.name])
        if a.shape != (n, *f.shape):
            raise SchemaError(f"episode {episode_id}: {f.name} has shape {a.shape}, "
                              f"expected {(n, *f.shape)}")
        if a.dtype != f.np_dtype:
            if not np.can_cast(a.dtype, f.np_dtype, "same_kind"):
                raise SchemaError(f"episode {episode_id}: {f.name} dtype {a.dtype} not castable to {f.dtype}")
            a = a.astype(f.np_dtype)
        batch[f.name] = np.ascontiguousarray(a)
        nbytes += a.nbytes
    for f in (f for f in fields if not f.dense):
        v = steps.get(f.name)
        try:
            arr = pa.nulls(n, f.arrow_type) if v is None else to_arrow(v, f.arrow_type)
        except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, ValueError) as e:
            raise SchemaError(f"episode {episode_id}: field {f.name}: {e}") from None
        batch[f.name] = arr
        nbytes += arr.nbytes
    action = batch["action"]
    src = steps.get("action_source")
    if src is None:
        src = "none" if action.null_count == n else "logged"
    src_arr = (pa.array(np.full(n, src, dtype=object), pa.string()) if isinstance(src, str)
               else to_arrow(src, pa.string()))
    for s in pc.unique(src_arr).to_pylist():
        if s is None or not ACTION_SOURCE_RE.match(s):
            raise SchemaError(f"episode {episode_id}: action_source {s!r} is not none, logged or pseudo:<id>")
    has_action = action.is_valid().to_numpy(zero_copy_only=False)
    says_none = pc.equal(src_arr, "none").to_numpy(zero_copy_only=False)
    if np.any(has_action == says_none):
        raise SchemaError(f"episode {episode_id}: action_source must be 'none' exactly where action is null")
    batch["action_source"] = src_arr
    for k, typ in (("reward", pa.float32()), ("timestamp", pa.float64())):
        v = steps.get(k)
        batch[k] = pa.nulls(n, typ) if v is None else to_arrow(v, typ)
    batch["episode_id"] = np.full(n, episode_id, np.int64)
    batch["t"] = np.arange(t0, t0 + n, dtype=np.int64)
    batch["done"] = np.zeros(n, bool)
    batch["_n"] = n
    batch["_bytes"] = nbytes
    return batch


def to_arrow(v, typ: pa.DataType) -> pa.Array:
    """Step values -> Arrow: sequences (None is null), numpy arrays, or numpy masked arrays
    (masked is null)."""
    if isinstance(v, np.ma.MaskedArray):
        return pa.array(np.ma.getdata(v), typ, mask=np.ma.getmaskarray(v))
    if isinstance(v, pa.Array):
        return v if v.type == typ else v.cast(typ)
    return pa.array(v, typ)
