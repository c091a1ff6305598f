"""Dataset names -> where the data is: ``pipelines/datasets.toml`` maps each environment name to a
local dataset directory (relative paths are under ``$LDD_DATA_ROOT``, default the repository's
``datasets/``), an optional Hub repo id, and the recipe that makes it. ``$LDD_DATASETS`` points at
another registry file."""
from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


@dataclass
class Entry:
    name: str
    path: str = ""
    hub: str = ""
    recipe: str = ""
    description: str = ""


def registry_file() -> Path:
    return Path(os.environ.get("LDD_DATASETS") or REPO / "pipelines" / "datasets.toml")


def data_root() -> Path:
    return Path(os.environ.get("LDD_DATA_ROOT") or REPO / "datasets")


def entries() -> dict[str, Entry]:
    f = registry_file()
    if not f.exists():
        return {}
    with open(f, "rb") as fh:
        raw = tomllib.load(fh)
    return {k: Entry(k, **v) for k, v in raw.items()}


def resolve(dataset: str) -> str:
    """A path or repo id ``ldd_data.open`` accepts. An existing path wins; then a registry name (its
    local directory when it exists, else its Hub repo id); anything else is passed on as a repo id."""
    if not dataset:
        raise ValueError("no dataset given (--dataset NAME | PATH | REPO_ID)")
    if Path(dataset).exists():
        return dataset
    reg = entries()
    if dataset in reg:
        e = reg[dataset]
        local = data_root() / e.path if e.path else None
        if local is not None and (local / "manifest.json").exists():
            return str(local)
        if e.hub:
            return e.hub
        how = f"; make it with `{e.recipe}`" if e.recipe else ""
        raise FileNotFoundError(f"dataset {dataset!r} ({registry_file()}) is not at {local}{how}")
    if "/" in dataset and not dataset.startswith((".", "/")):
        return dataset
    known = ", ".join(sorted(reg)) or "none"
    raise FileNotFoundError(f"{dataset!r} is neither a path nor a registered dataset (registered: {known})")
