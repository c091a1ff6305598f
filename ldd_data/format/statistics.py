"""Summary statistics computed while writing, so `stats` never rescans a dataset.

Each shard stores the full statistics of its own steps (``shards/<id>/stats.json``); the manifest
holds their merge, summarised. Statistics are plain JSON-able dicts; they merge by addition, but
for the numeric moments (mean and m2, merged by Chan et al.'s pairwise update).
"""
from __future__ import annotations

import heapq
import math
import re
from fractions import Fraction
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from ..jit import HAVE_NUMBA, njit
from .schema import EPISODE_LANGUAGE, FieldSpec

# Tokens for statistics (not the training tokenizer): lower-cased runs of word characters.
TOKEN_RE = re.compile(r"\w+")
TOP_TOKENS = 20


# ASCII text takes a faster path with the same tokens: every non-word character becomes a blank.
_ASCII_WORD = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_")
_TO_BLANK = str.maketrans({chr(i): " " for i in range(128) if chr(i) not in _ASCII_WORD})


def tokenize(text: str) -> list[str]:
    low = text.lower()
    if low.isascii():
        return low.translate(_TO_BLANK).split()
    return TOKEN_RE.findall(low)


# The tokens of blank-separated chunks seen lately: the same chunks ("Dlvl:1", "HP:12(12)", words
# of repeated messages) come back in every shard and column, so each is tokenised about once.
_CHUNK_TOKENS: dict[str, list[str]] = {}
CHUNK_CACHE = 1 << 16  # entries; the cache is emptied when full


def _chunk_tokens(chunk: str) -> list[str]:
    toks = _CHUNK_TOKENS.get(chunk)
    if toks is None:
        if len(_CHUNK_TOKENS) >= CHUNK_CACHE:
            _CHUNK_TOKENS.clear()
        toks = _CHUNK_TOKENS[chunk] = tokenize(chunk)
    return toks


def _new_numeric() -> dict[str, Any]:
    # mean (in two parts) and m2 (the sum of squared deviations from it) are the moments used; the
    # sums of values and squares are still added up, so that an ldd from before them resumes a dataset
    return {"count": 0, "nulls": 0, "min": None, "max": None, "sum": 0.0, "sumsq": 0.0,
            "mean": 0.0, "mean_lo": 0.0, "m2": 0.0}


Moments = tuple[int, float, float, float]  # count, mean, mean_lo (what the mean is beyond mean), m2


def _two_sum(a: float, b: float) -> tuple[float, float]:
    """a + b as the float nearest it and the rounding error (Knuth's TwoSum: exact)."""
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


def moments(d: dict) -> Moments:
    """The moments of a numeric entry. One written before they were kept has only the sums of
    values and squares: its moments are derived from them (as inexact as its std was then)."""
    n = d["count"]
    if "m2" in d:
        return n, d["mean"], d.get("mean_lo", 0.0), d["m2"]
    if not n:
        return 0, 0.0, 0.0, 0.0
    mean = d["sum"] / n
    return n, mean, 0.0, max(d["sumsq"] - d["sum"] * mean, 0.0)


def combine_moments(a: Moments, b: Moments) -> Moments:
    """The moments of two sets together, from theirs (Chan, Golub and LeVeque's pairwise update).
    Only the difference of the means is squared, and the means carry twice float64's digits (a
    time stamp's float mean is good to 1e-7 s only), so a large common offset costs no precision."""
    na, ha, la, qa = a
    nb, hb, lb, qb = b
    if not nb:
        return a
    if not na:
        return b
    n = na + nb
    delta = (hb - ha) + (lb - la)
    hi, lo = _two_sum(ha, la + delta * (nb / n))
    return n, hi, lo, qa + qb + delta * delta * (na * (nb / n))


def _add_moments(d: dict, batch: Moments) -> None:
    """Count a batch's moments into entry ``d``."""
    d["count"], d["mean"], d["mean_lo"], d["m2"] = combine_moments(moments(d), batch)


def _new_text() -> dict[str, Any]:
    return {"count": 0, "nulls": 0, "nonempty": 0, "tokens": 0, "token_counts": {}}


def new_field_stats(spec: FieldSpec) -> dict[str, Any]:
    if spec.dtype == "string":
        return {"type": "text", **_new_text()}
    d = {"type": "numeric", **_new_numeric()}
    if spec.kind in ("grid", "action") and spec.dtype not in ("float16", "float32", "float64"):
        d["histogram"] = {}
    return d


def _update_numeric(d: dict, values: np.ndarray, nulls: int = 0) -> None:
    d["nulls"] += int(nulls)
    if values.size == 0:
        return
    v = values.astype(np.float64, copy=False) if values.dtype != np.float64 else values
    lo, hi = float(v.min()), float(v.max())
    d["min"] = lo if d["min"] is None else min(d["min"], lo)
    d["max"] = hi if d["max"] is None else max(d["max"], hi)
    n = int(values.size)
    total = float(v.sum())
    d["sum"] += total
    d["sumsq"] += float(np.square(v).sum())
    # m2 about the batch's mean, in two passes (the second corrects the first's rounding of it)
    m0 = total / n  # what v.mean() computes
    dev = v - m0
    s1 = float(dev.sum())
    np.square(dev, out=dev)
    _add_moments(d, (n, *_two_sum(m0, s1 / n), max(float(dev.sum()) - s1 * s1 / n, 0.0)))


BLOCK = 1 << 16  # elements per bincount call: keeps its widened copy in cache


@njit
def _byte_counts_kernel(b: np.ndarray) -> np.ndarray:
    # four tables: consecutive equal bytes (blank screen runs) no longer wait on one counter
    c = np.zeros((4, 256), np.int64)
    n4 = b.size - b.size % 4
    for i in range(0, n4, 4):
        c[0, b[i]] += 1
        c[1, b[i + 1]] += 1
        c[2, b[i + 2]] += 1
        c[3, b[i + 3]] += 1
    for i in range(n4, b.size):
        c[0, b[i]] += 1
    return c[0] + c[1] + c[2] + c[3]


@njit
def _frame_counts_kernel(b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Counts of each byte value in frames b [T, F] (w: the same memory as uint64 [T, F / 8]).

    Consecutive frames (screens, grids) mostly repeat, so each cell's value is counted once per
    run of frames it stays the same: a changed cell adds the length of the run that just ended,
    and equal 8-byte words are skipped in one compare. A frame that changed much is counted whole
    instead (every run is closed there), so frames that never repeat cost about one direct count.
    """
    n, f = b.shape
    nw = w.shape[1]
    counts = np.zeros(256, np.int64)
    since = np.zeros(f, np.int64)  # the frame each cell's current run started at
    if n == 0:
        return counts
    for t in range(1, n):
        changed = 0
        for j in range(nw):
            if w[t, j] != w[t - 1, j]:
                changed += 1
                if 4 * changed > nw:  # close every run here (cells closed above add 0)
                    for c in range(f):
                        counts[b[t - 1, c]] += t - since[c]
                        since[c] = t
                    break
                for c in range(8 * j, 8 * j + 8):
                    old = b[t - 1, c]
                    if old != b[t, c]:
                        counts[old] += t - since[c]
                        since[c] = t
    for c in range(f):
        counts[b[n - 1, c]] += n - since[c]
    return counts


FRAME_BYTES_MIN = 64  # frames smaller than this are counted directly


def _byte_counts(b: np.ndarray) -> np.ndarray:
    """Counts of each byte value of b, an array of 1-byte values [T, ...] (compiled when Numba
    is there: frames of at least FRAME_BYTES_MIN bytes, a multiple of 8, by runs of repeats;
    anything else directly, ~1 GB/s, 6x numpy's bincount)."""
    b = np.ascontiguousarray(b)
    if not HAVE_NUMBA:
        return _byte_counts_numpy(b.reshape(-1))
    frame = b.size // b.shape[0] if b.ndim > 1 and b.shape[0] else 0
    if frame >= FRAME_BYTES_MIN and frame % 8 == 0:
        frames = b.reshape(b.shape[0], frame).view(np.uint8)
        return _frame_counts_kernel(frames, frames.view(np.uint64))
    return _byte_counts_kernel(b.reshape(-1).view(np.uint8))


def _byte_counts_numpy(b: np.ndarray) -> np.ndarray:
    """The numpy way: pairs of bytes are counted as uint16 (half the calls), then folded."""
    counts = np.zeros(256, np.int64)
    even = b.size - (b.size % 2)
    if even:
        pairs = b[:even].view(np.uint16)
        c16 = np.zeros(1 << 16, np.int64)
        for i in range(0, pairs.size, BLOCK):
            c16 += np.bincount(pairs[i:i + BLOCK], minlength=1 << 16)
        grid = c16.reshape(256, 256)  # [high byte, low byte]
        counts += grid.sum(axis=0) + grid.sum(axis=1)
    if b.size % 2:
        counts[b[-1]] += 1
    return counts


def _byte_histogram(counts: np.ndarray, dtype: np.dtype) -> dict[int, int]:
    """{value: count} of 1-byte values of ``dtype`` from their counts by byte [256]."""
    nz = np.nonzero(counts)[0]
    keys = nz.astype(np.uint8).view(dtype).astype(np.int64) if dtype != np.bool_ else nz
    return {int(k): int(counts[i]) for k, i in zip(keys, nz)}


def _histogram(values: np.ndarray) -> dict[int, int]:
    flat = values.ravel()
    if flat.size == 0:
        return {}
    if flat.dtype.itemsize == 1 and flat.dtype.kind in "biu":
        counts = _byte_counts(values.view(np.uint8) if values.flags.c_contiguous else flat.view(np.uint8))
        return _byte_histogram(counts, flat.dtype)
    if flat.dtype.itemsize == 2 and flat.dtype.kind in "iu":
        # bincount over the raw bit patterns: no widening copy of a large grid
        bits = flat.view(np.uint16)
        counts = np.zeros(1 << 16, np.int64)
        for i in range(0, bits.size, BLOCK):
            counts += np.bincount(bits[i:i + BLOCK], minlength=1 << 16)
        nz = np.nonzero(counts)[0]
        keys = nz.astype(np.uint16).view(flat.dtype).astype(np.int64)
        return {int(k): int(counts[i]) for k, i in zip(keys, nz)}
    lo, hi = int(flat.min()), int(flat.max())
    if hi - lo < (1 << 20):
        counts = np.bincount(flat.astype(np.int64) - lo)
        nz = np.nonzero(counts)[0]
        return {int(i + lo): int(counts[i]) for i in nz}
    vals, counts = np.unique(flat, return_counts=True)
    return {int(v): int(c) for v, c in zip(vals, counts)}


def _update_from_histogram(d: dict, hist: dict[int, int], nulls: int) -> None:
    """Moments of integer data from its histogram: exact, and no float copy of the grid."""
    d["nulls"] += int(nulls)
    h = d["histogram"]
    # one pass: the histogram, and the batch's sums in integers (exact): n m2 = n sum(k^2 c) - sum(k c)^2
    n = t = q = 0
    for k, c in hist.items():
        key = str(k)
        h[key] = h.get(key, 0) + c
        k, c = int(k), int(c)
        n += c
        t += k * c
        q += k * k * c
    if not hist:
        return
    lo, hi = float(min(hist)), float(max(hist))
    d["min"] = lo if d["min"] is None else min(d["min"], lo)
    d["max"] = hi if d["max"] is None else max(d["max"], hi)
    d["sum"] += float(t)
    d["sumsq"] += float(q)
    mean = t / n
    _add_moments(d, (n, mean, float(Fraction(t, n) - Fraction(mean)), (q * n - t * t) / n))


def _update_text(d: dict, arr: pa.Array) -> None:
    d["count"] += len(arr)
    d["nulls"] += arr.null_count
    vc = pc.value_counts(arr.drop_null())
    values, counts = vc.field("values"), vc.field("counts").to_numpy().astype(np.int64)
    keep = np.flatnonzero(pc.greater(pc.binary_length(values), 0).to_numpy(zero_copy_only=False))
    if not len(keep):
        return
    d["nonempty"] += int(counts[keep].sum())
    # Tokens never span a blank, so the tokens of all steps are those of the blank-separated chunks
    # of the distinct strings, each weighted by how often its string occurs; chunks repeat far more
    # than strings do ("HP:12(12)"), and each distinct one is tokenised once, in Python.
    # Token order (first seen) is kept as it was when the strings were tokenised by groups of
    # equal count: groups in the order their count first appears, strings in first-seen order.
    c = counts[keep]
    _, first, group = np.unique(c, return_index=True, return_inverse=True)
    rank = np.empty(len(first), np.int64)
    rank[np.argsort(first)] = np.arange(len(first))
    order = keep[np.argsort(rank[group.ravel()], kind="stable")]
    # ASCII whitespace never sits inside a UTF-8 character, and Arrow's splitter for it is ~2x its
    # splitter on one blank (runs of blanks make no empty chunks)
    lists = pc.ascii_split_whitespace(values.take(pa.array(order)))
    enc = pc.dictionary_encode(lists.flatten())  # distinct chunks, first seen first
    distinct = enc.dictionary
    weight = np.repeat(counts[order], pc.list_value_length(lists).to_numpy())
    # float sums of integers are exact below 2**53 occurrences
    per_chunk = np.rint(np.bincount(enc.indices.to_numpy(), weights=weight,
                                    minlength=len(distinct))).astype(np.int64)
    toks: dict[str, int] = {}
    for chunk, k in zip(distinct.to_pylist(), per_chunk.tolist()):
        for tok in _chunk_tokens(chunk):
            toks[tok] = toks.get(tok, 0) + k
    tc: dict = d["token_counts"]
    for tok, k in toks.items():
        tc[tok] = tc.get(tok, 0) + k
        d["tokens"] += k


def update_field_stats(d: dict, spec: FieldSpec, values) -> None:
    """Add a batch of per-step values (numpy for dense fields, pyarrow array for columns)."""
    if d["type"] == "text":
        _update_text(d, values if isinstance(values, pa.Array) else pa.array(values, pa.string()))
        return
    if isinstance(values, (pa.Array, pa.ChunkedArray)):
        nulls = values.null_count
        if pa.types.is_list(values.type):  # a list column: statistics of its elements
            values = pc.list_flatten(values)
        arr = values.drop_null().to_numpy(zero_copy_only=False)
    else:
        nulls, arr = 0, np.asarray(values)
    if "histogram" in d:
        _update_from_histogram(d, _histogram(arr), nulls)
    else:
        _update_numeric(d, arr, nulls)


def update_dense_stats(d: dict, spec: FieldSpec, parts: list[np.ndarray]) -> None:
    """``update_field_stats`` of the concatenation of ``parts`` (numpy [n_i, ...] of one dense
    field) without making it where the counts add up exactly: 1-byte integer grids are counted
    part by part. Other fields are concatenated (their float moments must be summed in one go to
    come out the same). Numba's kernels run without the GIL, so this may run in a thread."""
    if len(parts) == 1:
        update_field_stats(d, spec, parts[0])
        return
    dtype = parts[0].dtype
    if "histogram" in d and dtype.itemsize == 1 and dtype.kind in "biu":
        counts = np.zeros(256, np.int64)
        for p in parts:
            if p.size:
                counts += _byte_counts(np.ascontiguousarray(p).view(np.uint8))
        _update_from_histogram(d, _byte_histogram(counts, dtype), 0)
        return
    update_field_stats(d, spec, np.concatenate(parts))


def merge_field_stats(a: dict, b: dict) -> dict:
    """a + b, as a new dict."""
    out = {"type": a["type"]}
    for k in ("count", "nulls", "nonempty", "tokens", "sum", "sumsq"):
        if k in a:
            out[k] = a[k] + b[k]
    if "min" in a:
        mins = [x for x in (a["min"], b["min"]) if x is not None]
        maxs = [x for x in (a["max"], b["max"]) if x is not None]
        out["min"] = min(mins) if mins else None
        out["max"] = max(maxs) if maxs else None
        _, out["mean"], out["mean_lo"], out["m2"] = combine_moments(moments(a), moments(b))
    for key in ("histogram", "token_counts"):
        if key in a:
            m = dict(a[key])
            for k, c in b[key].items():
                m[k] = m.get(k, 0) + c
            out[key] = m
    return out


def _top_tokens(tc: dict[str, int], top: int) -> list[tuple[str, int]]:
    """The ``top`` most frequent tokens, ties by token: only those at least as frequent as the
    ``top``-th count are sorted (a vocabulary has thousands, and every commit summarises it)."""
    if len(tc) > top > 0:
        floor = heapq.nlargest(top, tc.values())[-1]
        tc = {t: c for t, c in tc.items() if c >= floor}
    return sorted(tc.items(), key=lambda kv: (-kv[1], kv[0]))[:top]


def summarise(d: dict, top: int = TOP_TOKENS) -> dict[str, Any]:
    """The manifest's view of full statistics: derived moments, vocabulary size, top tokens."""
    if d["type"] == "text":
        tc = d["token_counts"]
        top_tokens = _top_tokens(tc, top)
        return {"type": "text", "count": d["count"], "nulls": d["nulls"], "nonempty": d["nonempty"],
                "nonempty_fraction": d["nonempty"] / d["count"] if d["count"] else 0.0,
                "tokens": d["tokens"], "vocab_size": len(tc), "top_tokens": top_tokens}
    n, mean, _, m2 = moments(d)  # mean is the float nearest the two-part mean
    std = math.sqrt(m2 / n) if n else None
    mean = mean if n else None
    out = {"type": "numeric", "count": n, "nulls": d["nulls"], "min": d["min"], "max": d["max"],
           "mean": mean, "std": std}
    if "histogram" in d:
        out["histogram"] = dict(sorted(d["histogram"].items(), key=lambda kv: int(kv[0])))
    return out


# -- a dataset's statistics: {"steps": {field: stats}, "episodes": {language field: stats}}
def empty_dataset_stats(fields: list[FieldSpec]) -> dict[str, Any]:
    """Statistics of no steps: one entry per field, and per episode language field."""
    steps = {f.name: new_field_stats(f) for f in fields}
    eps = {n: new_field_stats(FieldSpec(n, "string", (), "text")) for n in EPISODE_LANGUAGE}
    return {"steps": steps, "episodes": eps}


def merge_dataset_stats(a: dict, b: dict) -> dict:
    """``a`` and ``b`` together (entries only ``b`` has are dropped: ``a`` names the fields)."""
    return {scope: {k: merge_field_stats(a[scope][k], b[scope][k]) if k in b[scope] else a[scope][k]
                    for k in a[scope]} for scope in a}


def summarise_dataset_stats(stats: dict) -> dict:
    """The manifest's ``stats``: each entry summarised."""
    return {scope: {k: summarise(v) for k, v in d.items()} for scope, d in stats.items()}
