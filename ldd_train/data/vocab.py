"""Word vocabularies built from a dataset's own text (no downloads), versioned and cached.

Tokens are lower-cased runs of word characters (``\\w+``). Id 0 is padding, id 1 unknown. A vocabulary
keeps the tokens seen at least ``min_count`` times, most frequent first, at most ``max_size`` ids
(padding and unknown included). It is cached per setting as
``<dataset>/cache/vocab-<field>-v1-min<min_count>-max<max_size|all>.json`` and rebuilt when the
dataset's manifest (its fingerprint) or the tokenizer settings change; a read-only dataset uses a
user cache dir (``$LDD_CACHE``, else ``$XDG_CACHE_HOME/ldd``, else ``~/.cache/ldd``).
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import tempfile
from collections import Counter
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from ldd_data.format.schema import EPISODE_LANGUAGE
from ldd_data.jit import HAVE_NUMBA, njit

VOCAB_VERSION = 1
PAD, UNK = "<pad>", "<unk>"
PAD_ID, UNK_ID = 0, 1
PATTERN = r"\w+"
_WORD = re.compile(PATTERN)
_ASCII_TOKEN = re.compile(r"[0-9a-z_]+")  # what \w+ of lower-cased ASCII text yields

log = logging.getLogger(__name__)



# -- the compiled ASCII tokenizer: \w+ of lower-cased ASCII is [0-9a-z_]+ after mapping A-Z to a-z.
# Tokens are looked up by an FNV-1a hash with linear probing and checked byte by byte (exact).
@njit
def _fnv(b, lo, hi):
    h = np.uint64(14695981039346656037)
    for p in range(lo, hi):
        c = b[p]
        if 65 <= c <= 90:
            c += 32
        h = (h ^ np.uint64(c)) * np.uint64(1099511628211)
    return h


@njit
def _hash_table(vbytes, voff, nslots):
    slots = np.full(nslots, -1, np.int64)
    mask = np.uint64(nslots - 1)
    for v in range(len(voff) - 1):
        j = _fnv(vbytes, voff[v], voff[v + 1]) & mask
        while slots[j] >= 0:
            j = (j + np.uint64(1)) & mask
        slots[j] = v
    return slots


@njit
def _encode_ascii(data, bounds, vbytes, voff, vids, slots, max_len, out):
    mask = np.uint64(len(slots) - 1)
    for i in range(len(bounds) - 1):
        p, end, k = bounds[i], bounds[i + 1], 0
        while p < end and k < max_len:
            c = data[p]
            if not (48 <= c <= 57 or 65 <= c <= 90 or 97 <= c <= 122 or c == 95):
                p += 1
                continue
            s = p
            while p < end:
                c = data[p]
                if not (48 <= c <= 57 or 65 <= c <= 90 or 97 <= c <= 122 or c == 95):
                    break
                p += 1
            j = _fnv(data, s, p) & mask
            tok = 1  # UNK_ID
            while slots[j] >= 0:
                v = slots[j]
                a = voff[v]
                if voff[v + 1] - a == p - s:
                    same = True
                    for q in range(p - s):
                        c = data[s + q]
                        if 65 <= c <= 90:
                            c += 32
                        if c != vbytes[a + q]:
                            same = False
                            break
                    if same:
                        tok = vids[v]
                        break
                j = (j + np.uint64(1)) & mask
            out[i, k] = tok
            k += 1


def tokenize(text: str | None) -> list[str]:
    return _WORD.findall(text.lower()) if text else []


def manifest_fingerprint(ds) -> str:
    return hashlib.sha256(json.dumps(ds.manifest, sort_keys=True, default=str).encode()).hexdigest()


def user_cache_dir() -> Path:
    if os.environ.get("LDD_CACHE"):
        return Path(os.environ["LDD_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "ldd"


class Vocab:
    """Token <-> id map with padding (0) and unknown (1) ids."""

    def __init__(self, tokens: Iterable[str], field: str = "", fingerprint: str = "",
                 min_count: int = 1, max_size: int | None = None):
        self.itos = [PAD, UNK] + [t for t in tokens if t not in (PAD, UNK)]
        self.stoi = {t: i for i, t in enumerate(self.itos)}
        self.field, self.fingerprint = field, fingerprint
        self.min_count, self.max_size = min_count, max_size
        self._cache: dict[tuple[str | None, int], np.ndarray] = {}
        self.path: Path | None = None

    def __len__(self) -> int:
        return len(self.itos)

    def settings(self) -> dict:
        return {"version": VOCAB_VERSION, "pattern": PATTERN, "lower": True, "pad": PAD, "unk": UNK,
                "min_count": self.min_count, "max_size": self.max_size}

    def _ids(self, text: str | None, max_len: int) -> list[int]:
        return [self.stoi.get(w, UNK_ID) for w in tokenize(text)[:max_len]]

    def encode(self, text: str | None, max_len: int) -> np.ndarray:
        """Token ids, truncated to ``max_len`` and right-padded with 0."""
        key = (text, max_len)
        out = self._cache.get(key)
        if out is None:
            ids = self._ids(text, max_len)
            out = np.zeros(max_len, np.int64)
            out[:len(ids)] = ids
            if len(self._cache) < 1 << 16:
                self._cache[key] = out
        return out

    def encode_table(self, texts: list, max_len: int, dtype=np.int64) -> np.ndarray:
        """``[len(texts), max_len]`` ids, one row per text, as ``encode`` gives them (meant for
        distinct texts, a dictionary's values; it does not fill the per-string cache).

        ASCII texts go through one compiled pass over their concatenated bytes (when Numba is
        there): the regex costs ~20 us per status line, and every status line of a game is a
        distinct text. Others are tokenised with the regex."""
        out = np.zeros((len(texts), max_len), dtype)
        if HAVE_NUMBA and len(texts) > 8:
            ascii_ = [i for i, t in enumerate(texts) if t and t.isascii()]
            if ascii_:
                sub = [texts[i] for i in ascii_]
                data = np.frombuffer("".join(sub).encode("ascii"), np.uint8)
                bounds = np.zeros(len(sub) + 1, np.int64)
                np.cumsum(np.fromiter(map(len, sub), np.int64, len(sub)), out=bounds[1:])
                rows = np.zeros((len(sub), max_len), dtype)
                _encode_ascii(data, bounds, *self._ascii_table(), max_len, rows)
                out[np.asarray(ascii_)] = rows
            rest = [i for i, t in enumerate(texts) if t and not t.isascii()]
        else:
            rest = [i for i, t in enumerate(texts) if t]
        for i in rest:
            ids = self._ids(texts[i], max_len)
            out[i, :len(ids)] = ids
        return out

    def _ascii_table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The tokens an ASCII text can produce (lower-case ``[0-9a-z_]+``), as concatenated bytes,
        offsets, ids and an open-addressing hash table of them, for ``_encode_ascii``."""
        t = self.__dict__.get("_ascii")
        if t is None:
            words = [(w, i) for w, i in self.stoi.items() if _ASCII_TOKEN.fullmatch(w)]
            vbytes = np.frombuffer("".join(w for w, _ in words).encode("ascii"), np.uint8)
            voff = np.zeros(len(words) + 1, np.int64)
            np.cumsum(np.fromiter((len(w) for w, _ in words), np.int64, len(words)), out=voff[1:])
            vids = np.fromiter((i for _, i in words), np.int64, len(words))
            slots = _hash_table(vbytes, voff, 1 << max(4, (2 * len(words)).bit_length()))
            t = self._ascii = (vbytes, voff, vids, slots)
        return t

    def encode_many(self, texts: list, max_len: int) -> np.ndarray:
        # steps repeat their texts heavily: tokenise each distinct one once, then gather
        distinct: dict = {}
        idx = np.fromiter((distinct.setdefault(s, len(distinct)) for s in texts), np.intp, len(texts))
        return self.encode_table(list(distinct), max_len)[idx]

    def decode(self, ids) -> str:
        return " ".join(self.itos[int(i)] for i in ids if int(i) != PAD_ID)

    def to_json(self) -> dict:
        return {**self.settings(), "field": self.field, "manifest_sha256": self.fingerprint,
                "tokens": self.itos[2:]}

    @classmethod
    def from_json(cls, d: dict) -> Vocab:
        return cls(d["tokens"], d.get("field", ""), d.get("manifest_sha256", ""),
                   d.get("min_count", 1), d.get("max_size"))


def _count(ds, field: str) -> Counter:
    counts: Counter = Counter()
    if field in EPISODE_LANGUAGE or field not in ds.field_names:
        if field not in ds.episodes.column_names:
            raise KeyError(f"{ds.name}: no text field or episode column {field!r}")
        for s in ds.episodes[field].to_pylist():
            counts.update(tokenize(s))
        return counts
    # steps repeat their texts a lot: count ids of distinct strings, tokenise each string once
    chunk = 1 << 16
    per = np.zeros(0, np.int64)
    for lo in range(0, ds.num_steps, chunk):
        codes = ds.text_codes(lo, min(ds.num_steps, lo + chunk), field)
        c = np.bincount(codes[codes >= 0], minlength=len(per))
        c[:len(per)] += per
        per = c
    values = ds.text_values(field)
    for i in np.flatnonzero(per):
        for w in tokenize(values[i]):
            counts[w] += int(per[i])
    return counts


def _check_settings(min_count: int, max_size: int | None) -> None:
    if int(min_count) != min_count or min_count < 1:
        raise ValueError(f"min_count must be an integer >= 1, not {min_count!r}")
    if max_size is not None and (int(max_size) != max_size or max_size < 2):
        raise ValueError(f"max_size must be None or an integer >= 2 (padding and unknown), not {max_size!r}")


def build_vocab(ds, field: str, min_count: int = 1, max_size: int | None = None) -> Vocab:
    """The vocabulary of ``field``: tokens counted at least ``min_count`` times, most frequent first
    (ties alphabetical), cut to ``max_size`` ids including padding and unknown."""
    _check_settings(min_count, max_size)
    counts = _count(ds, field)
    toks = sorted((w for w, c in counts.items() if c >= min_count), key=lambda w: (-counts[w], w))
    if max_size is not None:
        toks = toks[:max(0, max_size - 2)]
    return Vocab(toks, field, manifest_fingerprint(ds), min_count, max_size)


def cache_name(field: str, min_count: int = 1, max_size: int | None = None) -> str:
    """Cache file name of a vocabulary: one file per field and setting."""
    return f"vocab-{field}-v{VOCAB_VERSION}-min{min_count}-max{'all' if max_size is None else max_size}.json"


def _candidates(ds, field: str, fp: str, cache_dir: str | Path | None,
                min_count: int = 1, max_size: int | None = None) -> list[Path]:
    name = cache_name(field, min_count, max_size)
    if cache_dir is not None:
        return [Path(cache_dir) / name]
    out = []
    root = getattr(ds, "root", None)
    if root is not None:
        out.append(Path(root) / "cache" / name)
    out.append(user_cache_dir() / "vocab" / fp[:16] / name)
    return out


def load_vocab(ds, field: str, min_count: int = 1, max_size: int | None = None,
               cache_dir: str | Path | None = None, rebuild: bool = False) -> Vocab:
    """The cached vocabulary of ``field`` for these settings (``min_count``, ``max_size``: see
    ``build_vocab``) if it matches the dataset, else a fresh build, written to the first writable
    cache location."""
    _check_settings(min_count, max_size)
    min_count, max_size = int(min_count), None if max_size is None else int(max_size)
    fp = manifest_fingerprint(ds)
    want = Vocab([], field, fp, min_count, max_size)
    paths = _candidates(ds, field, fp, cache_dir, min_count, max_size)
    if not rebuild:
        for p in paths:
            try:
                d = json.loads(p.read_text())
            except (OSError, ValueError):
                continue
            if (d.get("manifest_sha256") == fp and d.get("field") == field
                    and all(d.get(k) == v for k, v in want.settings().items())):
                v = Vocab.from_json(d)
                v.path = p
                return v
    v = build_vocab(ds, field, min_count, max_size)
    for p in paths:
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=".vocab-", suffix=".tmp")
            with os.fdopen(fd, "w") as f:
                json.dump(v.to_json(), f, ensure_ascii=False)
            os.replace(tmp, p)
            v.path = p
            break
        except OSError:
            continue
    else:
        log.warning("%s: the vocabulary of %r could not be cached (tried %s); it is rebuilt next time",
                    ds.name, field, ", ".join(map(str, paths)))
    return v
