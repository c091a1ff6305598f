from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from ldd_data import Episode, FieldSpec, Provenance

# One field of every kind and storage: dense grids (2-d, 3-d), a dense vector, text, scalars, action.
ALL_FIELDS = [
    FieldSpec("tty_chars", "uint8", (24, 80), "grid"),
    FieldSpec("symbols", "int16", (3, 4, 2), "grid"),
    FieldSpec("cursor", "int16", (2,), "scalar"),
    FieldSpec("message", "string", (), "text"),
    FieldSpec("hp", "int32", (), "scalar"),
    FieldSpec("value", "float32", (), "scalar"),
    FieldSpec("action", "int64", (), "action"),
]
TEXTS = ["", "héllo wörld", "日本語 テキスト", "You see here a scroll.--More--", None, "emoji 🐉 ok"]


def make_episode(rng: np.random.Generator, n: int, split: str = "train", logged: bool = True,
                 source: str = "test") -> Episode:
    steps = {
        "tty_chars": rng.integers(32, 127, (n, 24, 80), dtype=np.uint8),
        "symbols": rng.integers(-500, 500, (n, 3, 4, 2)).astype(np.int16),
        "cursor": rng.integers(0, 80, (n, 2)).astype(np.int16),
        "message": [TEXTS[i] for i in rng.integers(0, len(TEXTS), n)],
        "hp": [None if i % 7 == 3 else int(i) for i in range(n)],
        "value": rng.standard_normal(n).astype(np.float32),
        "reward": rng.standard_normal(n).astype(np.float32),
        "timestamp": 1.6e9 + np.arange(n, dtype=np.float64),
    }
    if logged:
        steps["action"] = rng.integers(0, 10, n)
        steps["action_source"] = "logged"
    return Episode(steps=steps, source=source, split=split, task="défeat the órder", manual=None,
                   instruction="", goal="🐉", won=bool(rng.integers(2)), score=float(n), death=None,
                   provenance=Provenance("a/b.ttyrec", "00" * 32, "test", "1", "MIT"),
                   metadata={"n": n, "name": "ünï"})


@pytest.fixture
def rng():
    return np.random.default_rng(0)


def hub_cache(tmp_path: Path, folder: Path, repo: str = "ldd-test/tiny") -> Path:
    """A Hugging Face cache laid out as huggingface_hub writes one, holding ``folder`` as the one
    snapshot of dataset ``repo``: the Hub itself cannot be reached here, its offline lookup can."""
    owner, name = repo.split("/")
    commit = "0123456789abcdef0123456789abcdef01234567"
    base = tmp_path / "cache" / f"datasets--{owner}--{name}"
    (base / "refs").mkdir(parents=True)
    (base / "refs" / "main").write_text(commit)
    shutil.copytree(folder, base / "snapshots" / commit)
    return tmp_path / "cache"
