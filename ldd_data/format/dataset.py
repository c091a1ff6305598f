"""The dataset interface every backend offers (``Dataset``), and the conversions they share.

The backends are ``reader.LocalDataset`` (a native directory) and ``hub.HubDataset`` (an exported
folder or a Hub snapshot); ``ldd_data.backends.open_dataset`` chooses one. This base is in its own
module so that neither backend imports the other.

Step values come back as numpy arrays (dense fields ``[n, *shape]``, numeric columns ``[n]``) and
lists of ``str | None`` (text). Null numeric values read as -1 (integers) or NaN (floats);
``action_source`` says which actions are real.
"""
from __future__ import annotations

import json
from collections.abc import Iterable
from functools import cached_property
from itertools import islice
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from .schema import STEP_RESERVED, FieldSpec


def column_to_numpy(col: pa.Array | pa.ChunkedArray, typ: pa.DataType):
    """Step-table column -> numpy (numeric, nulls filled) or list (strings, list columns)."""
    if pa.types.is_string(typ) or pa.types.is_large_string(typ) or pa.types.is_list(typ):
        return col.to_pylist()
    if col.null_count:
        fill = np.nan if pa.types.is_floating(typ) else (False if pa.types.is_boolean(typ) else -1)
        col = col.fill_null(pa.scalar(fill, typ) if not isinstance(fill, float) else fill)
    return np.asarray(col.to_numpy(zero_copy_only=False)).astype(typ.to_pandas_dtype(), copy=False)


class Dataset:
    """What every dataset offers, wherever it is stored (native directory, exported folder, Hub).

    Backends provide ``episodes`` and ``read``; everything else is shared. What a consumer may
    use (the training stream among them) is this class's public methods and attributes, and
    nothing else; no probing for a backend's own hooks. For fast sequential reading:

    - ``direct_reads``: True where ``read_into`` of a few steps is cheap (no per-call table work);
      a consumer then reads straight into its batch.
    - ``decodes_ahead``: True where ``decode_ahead`` really decodes on threads of its own.
    - ``set_chunk_cache(max_chunks)``: bound the decoded-chunk cache (ignored by a backend
      without one, e.g. the Hub reader).
    - ``set_decode_threads(n)``: threads for ``decode_ahead``; a backend that cannot decode ahead
      accepts 0 and raises ``ValueError`` for more.
    - ``decode_ahead(spans, names)``: a hint to decode what reading ``spans`` will need; a no-op
      where ``decodes_ahead`` is False.
    """

    manifest: dict[str, Any]
    fields: list[FieldSpec]

    # -- to provide
    @property
    def episodes(self) -> pa.Table:  # sorted by offset
        raise NotImplementedError

    def read(self, start: int, stop: int, fields: Iterable[str] | None = None
             ) -> tuple[pa.Table, dict[str, np.ndarray]]:
        """Steps ``[start, stop)`` as stored: the step-table columns (Arrow, nulls kept) and the
        dense fields (numpy), in global order (episodes back to back, as the offsets say)."""
        raise NotImplementedError

    # -- shared
    def steps(self, start: int, stop: int, fields: Iterable[str] | None = None) -> dict[str, Any]:
        """Steps ``[start, stop)`` as numpy arrays and string lists (see the module docstring)."""
        table, dense = self.read(start, stop, fields)
        out: dict[str, Any] = {n: column_to_numpy(table[n], table.schema.field(n).type)
                               for n in table.column_names}
        out.update(dense)
        return out

    # Text as ids: each distinct string of a text field gets one id per Dataset object, so a
    # consumer (a tokenizer) can work per distinct string instead of per step.
    def text_values(self, name: str) -> list[str]:
        """The distinct strings of text field ``name`` that ``text_codes`` ids refer to (so far;
        the list grows as reads reach new strings; do not modify it)."""
        return self._text_dict(name)[1]

    def text_codes(self, start: int, stop: int, name: str) -> np.ndarray:
        """Steps ``[start, stop)`` of text field ``name`` as int32 ids into ``text_values(name)``;
        -1 where the value is null."""
        return self._codes_of(name, self.steps(start, stop, [name])[name])

    def _text_dict(self, name: str) -> tuple[dict[str, int], list[str]]:
        d = self.__dict__.setdefault("_text_dicts", {})
        if name not in d:
            if name not in {f.name for f in self.fields if f.kind == "text"}:
                raise KeyError(f"{self.name}: no text field {name!r}")
            d[name] = ({}, [])
        return d[name]

    def _ids_of(self, name: str, values: list) -> np.ndarray:
        """Ids of distinct ``values`` (strings), adding new ones to the field's dictionary."""
        ids, vals = self._text_dict(name)
        n0 = len(ids)
        out = np.fromiter((ids.setdefault(v, len(ids)) for v in values), np.int32, len(values))
        vals.extend(islice(ids, n0, None))  # the keys added, in id order (dicts keep insertion order)
        return out

    def _codes_of(self, name: str, texts: list) -> np.ndarray:
        distinct = list(dict.fromkeys(t for t in texts if t is not None))
        local = {v: i for v, i in zip(distinct, self._ids_of(name, distinct).tolist())}
        return np.fromiter((-1 if t is None else local[t] for t in texts), np.int32, len(texts))

    def read_into(self, start: int, stop: int, out: dict[str, np.ndarray]) -> None:
        """Write steps ``[start, stop)`` into the caller's arrays (each ``[stop - start, ...]``,
        e.g. views of a batch): dense fields and numeric step columns as ``steps`` gives them,
        text fields as ``text_codes`` ids (int32)."""
        text = {f.name for f in self.fields if f.kind == "text"}
        data = self.steps(start, stop, [n for n in out if n not in STEP_RESERVED])  # one read
        for n, a in out.items():
            a[...] = self._codes_of(n, data[n]) if n in text else data[n]

    direct_reads = False  # True where read_into of a few steps is cheap (no per-call table work)
    decodes_ahead = False  # True where decode_ahead decodes on threads of its own

    def set_chunk_cache(self, max_chunks: int | None = None) -> None:
        """Keep at most ``max_chunks`` decoded chunks per dense array (None: only the byte limit);
        a backend without a chunk cache ignores it."""

    def set_decode_threads(self, n: int) -> None:
        """Decode chunks ahead on ``n`` threads when asked (``decode_ahead``); 0: off. This
        backend cannot: 0 is accepted, more raises ValueError."""
        if int(n) > 0:
            raise ValueError(f"{self.name}: {type(self).__name__} cannot decode ahead "
                             "(decodes_ahead is False); use decode_threads=0")

    def decode_ahead(self, spans: Iterable[tuple[int, int]], names: Iterable[str]) -> None:
        """A hint: start decoding what reading steps ``spans`` ([start, stop) pairs) of fields
        ``names`` will need. Here a no-op (``decodes_ahead`` is False)."""

    def _check_range(self, start: int, stop: int) -> None:
        if not 0 <= start <= stop <= self.num_steps:
            raise IndexError(f"{self.name}: steps [{start}, {stop}) outside [0, {self.num_steps})")

    def _column_names(self, cols: list[FieldSpec]) -> list[str]:
        return ["episode_id", "t"] + [f.name for f in cols] + ["action_source", "reward", "done", "timestamp"]

    @property
    def name(self) -> str:
        return self.manifest["name"]

    @property
    def num_steps(self) -> int:
        return int(self.manifest["counts"]["steps"])

    @property
    def num_episodes(self) -> int:
        return int(self.manifest["counts"]["episodes"])

    @property
    def field_names(self) -> list[str]:
        return [f.name for f in self.fields]

    @cached_property
    def _index(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[int, int]]:
        ep = self.episodes
        ids = ep["episode_id"].to_numpy()
        offs = ep["offset"].to_numpy()
        lens = ep["length"].to_numpy()
        return ids, offs, lens, {int(e): i for i, e in enumerate(ids)}

    def episode_ids(self, split: str | None = None) -> list[int]:
        ep = self.episodes
        if split is not None:
            ep = ep.filter(pc.equal(ep["split"], split))
        return ep["episode_id"].to_pylist()

    def episode_info(self, episode_id: int) -> dict[str, Any]:
        """The episode's row: language, outcome, provenance, metadata (parsed)."""
        i = self._row(episode_id)
        row = self.episodes.slice(i, 1).to_pylist()[0]
        row["metadata"] = json.loads(row["metadata"]) if row.get("metadata") else {}
        return row

    def _row(self, episode_id: int) -> int:
        try:
            return self._index[3][int(episode_id)]
        except KeyError:
            raise KeyError(f"{self.name}: no episode {episode_id}") from None

    def episode(self, episode_id: int, fields: Iterable[str] | None = None) -> dict[str, Any]:
        """All steps of one episode (a dict of arrays and string lists)."""
        i = self._row(episode_id)
        _, offs, lens, _ = self._index
        return self.steps(int(offs[i]), int(offs[i] + lens[i]), fields)

    def window(self, episode_id: int, t: int, length: int,
               fields: Iterable[str] | None = None) -> dict[str, Any]:
        """Steps ``t .. t+length-1`` of one episode (clipped to its end)."""
        i = self._row(episode_id)
        _, offs, lens, _ = self._index
        if not 0 <= t < lens[i]:
            raise IndexError(f"episode {episode_id} has {lens[i]} steps; no step {t}")
        return self.steps(int(offs[i] + t), int(offs[i] + min(lens[i], t + length)), fields)

    def _select(self, fields: Iterable[str] | None) -> tuple[list[FieldSpec], list[FieldSpec]]:
        spec = {f.name: f for f in self.fields}
        names = list(spec) if fields is None else list(fields)
        unknown = [n for n in names if n not in spec and n not in STEP_RESERVED]
        if unknown:
            raise KeyError(f"{self.name}: no fields {unknown}; it has {list(spec)}")
        chosen = [spec[n] for n in names if n in spec]
        return [f for f in chosen if f.dense], [f for f in chosen if not f.dense]
