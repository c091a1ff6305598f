"""Word vocabularies built from a dataset's own text (no downloads), versioned and cached.

Tokens are lower-cased runs of word characters (``\\w+``). Id 0 is padding, id 1 unknown. A vocabulary
is cached as ``<dataset>/cache/vocab-<field>-v1.json`` and rebuilt when the dataset's manifest
(its fingerprint) or the tokenizer settings change; a read-only dataset uses a user cache dir
(``$LDD_CACHE``, else ``$XDG_CACHE_HOME/ldd``, else ``~/.cache/ldd``).
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
from collections import Counter
from pathlib import Path
from typing import Iterable

import numpy as np

VOCAB_VERSION = 1
PAD, UNK = "<pad>", "<unk>"
PAD_ID, UNK_ID = 0, 1
PATTERN = r"\w+"
_WORD = re.compile(PATTERN)

EPISODE_TEXT = ("task", "instruction", "manual", "goal")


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

    def encode(self, text: str | None, max_len: int) -> np.ndarray:
        """Token ids, truncated to ``max_len`` and right-padded with 0."""
        key = (text, max_len)
        out = self._cache.get(key)
        if out is None:
            ids = [self.stoi.get(w, UNK_ID) for w in tokenize(text)[:max_len]]
            out = np.zeros(max_len, np.int64)
            out[:len(ids)] = ids
            if len(self._cache) < 1 << 16:
                self._cache[key] = out
        return out

    def encode_many(self, texts: list, max_len: int) -> np.ndarray:
        out = np.zeros((len(texts), max_len), np.int64)
        for i, s in enumerate(texts):
            if s:
                out[i] = self.encode(s, max_len)
        return out

    def decode(self, ids) -> str:
        return " ".join(self.itos[int(i)] for i in ids if int(i) != PAD_ID)

    def to_json(self) -> dict:
        return {**self.settings(), "field": self.field, "manifest_sha256": self.fingerprint,
                "tokens": self.itos[2:]}

    @classmethod
    def from_json(cls, d: dict) -> "Vocab":
        return cls(d["tokens"], d.get("field", ""), d.get("manifest_sha256", ""),
                   d.get("min_count", 1), d.get("max_size"))


def _count(ds, field: str) -> Counter:
    counts: Counter = Counter()
    if field in EPISODE_TEXT or field not in ds.field_names:
        if field not in ds.episodes.column_names:
            raise KeyError(f"{ds.name}: no text field or episode column {field!r}")
        for s in ds.episodes[field].to_pylist():
            counts.update(tokenize(s))
        return counts
    chunk = 1 << 16
    for lo in range(0, ds.num_steps, chunk):
        texts = ds.steps(lo, min(ds.num_steps, lo + chunk), fields=[field])[field]
        for s, n in Counter(texts).items():  # steps repeat messages a lot
            if s:
                for w in tokenize(s):
                    counts[w] += n
    return counts


def build_vocab(ds, field: str, min_count: int = 1, max_size: int | None = None) -> Vocab:
    counts = _count(ds, field)
    toks = sorted((w for w, c in counts.items() if c >= min_count), key=lambda w: (-counts[w], w))
    if max_size is not None:
        toks = toks[:max(0, max_size - 2)]
    return Vocab(toks, field, manifest_fingerprint(ds), min_count, max_size)


def _candidates(ds, field: str, fp: str, cache_dir: str | Path | None) -> list[Path]:
    name = f"vocab-{field}-v{VOCAB_VERSION}.json"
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
    """The cached vocabulary of ``field`` if it matches the dataset and settings, else a fresh
    build, written to the first writable cache location."""
    fp = manifest_fingerprint(ds)
    want = Vocab([], field, fp, min_count, max_size)
    paths = _candidates(ds, field, fp, cache_dir)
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
    return v
