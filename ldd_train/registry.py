"""Dataset names -> where the data is. ``pipelines/datasets.toml`` maps each name to a local dataset
directory (``path``, under the data root: ``$LDD_DATA_ROOT``, default the repository's ``data/``, where
the README's commands write), the copy ``make demo`` leaves (``demo``, under the repository), an
optional Hub repo id (``hub``), the command that builds the dataset alone (``make``, run by ``ldd-train
pretrain --make``) and the whole recipe (``recipe``). ``$LDD_DATASETS`` points at another registry file.

A name resolves to the first that exists: the local dataset, the demo's copy (a smaller dataset never
hides a larger local one), the Hub id. Commands in the file are relative to the repository and run there,
so they work from any directory."""
from __future__ import annotations

import logging
import os
import shlex
import subprocess
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

from ldd_data.backends import is_hub_id, missing_path
from ldd_data.format.manifest import MANIFEST

from .config import ConfigError, InputError

REPO = Path(__file__).resolve().parents[1]
log = logging.getLogger(__name__)


@dataclass
class Entry:
    name: str
    path: str = ""
    """The dataset directory, under the data root."""
    demo: str = ""
    """The copy ``make demo`` writes (relative to the repository), used when ``path`` is absent."""
    hub: str = ""
    """A Hub repo id, used when neither local copy exists."""
    make: str = ""
    """A shell command (run in the repository) that builds this dataset alone: ``pretrain --make``."""
    recipe: str = ""
    """The whole recipe: the dataset, pretraining and its score."""
    description: str = ""


def registry_file() -> Path:
    return Path(os.environ.get("LDD_DATASETS") or REPO / "pipelines" / "datasets.toml")


def data_root() -> Path:
    return Path(os.environ.get("LDD_DATA_ROOT") or REPO / "data")


def root_note() -> str:
    """The data root and how to change it, for messages."""
    if os.environ.get("LDD_DATA_ROOT"):
        return f"the data root {data_root()} ($LDD_DATA_ROOT)"
    return f"the data root {data_root()} (the default; set LDD_DATA_ROOT to look elsewhere)"


def entries() -> dict[str, Entry]:
    f = registry_file()
    if not f.exists():
        return {}
    with open(f, "rb") as fh:
        raw = tomllib.load(fh)
    return {k: Entry(k, **v) for k, v in raw.items()}


def _is_dataset(p: Path | None) -> bool:
    return p is not None and (p / MANIFEST).exists()


def local_path(e: Entry) -> Path | None:
    return data_root() / e.path if e.path else None


def in_repo(command: str) -> str:
    """A registry command to paste anywhere: ``bash pipelines/x.sh`` -> ``bash /repo/pipelines/x.sh``."""
    return " ".join(str(REPO / w) if w.startswith("pipelines/") else w for w in shlex.split(command))


def how_to_make(e: Entry) -> str:
    ways = []
    if e.make:
        ways.append(f"`ldd-train pretrain --dataset {e.name} --make ...` "
                    f"(builds it with `{in_repo(e.make)}`)")
    if e.recipe:
        ways.append(f"the whole recipe `{in_repo(e.recipe)}` (its header lists the sizes it takes)")
    if e.demo:
        ways.append(f"`make demo` for a small copy ({REPO / e.demo})")
    return "; make it with " + ", or ".join(ways) if ways else ""


def resolve(dataset: str) -> str:
    """A path or repo id ``ldd_data.open`` accepts. An existing path wins; then a registry name (its
    local directory, else the demo's copy, else its Hub repo id); then a Hub repo id (``owner/name``
    that is not a local path). A name that is none of these is one line naming what was searched."""
    if not dataset:
        raise ValueError("no dataset given (--dataset NAME | PATH | REPO_ID)")
    if Path(dataset).expanduser().exists():
        return dataset
    reg = entries()
    if dataset in reg:
        e = reg[dataset]
        local = local_path(e)
        if _is_dataset(local):
            log.info("dataset %r: %s (under %s)", dataset, local, root_note())
            return str(local)
        demo = REPO / e.demo if e.demo else None
        if _is_dataset(demo):
            log.info("dataset %r: %s is absent, using the demo's copy %s", dataset, local, demo)
            return str(demo)
        if e.hub:
            return e.hub
        raise FileNotFoundError(f"dataset {dataset!r} ({registry_file()}): looked for {local} under "
                                f"{root_note()}{how_to_make(e)}")
    if is_hub_id(dataset):
        return dataset
    if "/" in dataset or dataset.startswith((".", "~")):
        raise missing_path(dataset)
    known = ", ".join(sorted(reg)) or "none"
    raise FileNotFoundError(f"{dataset!r} is neither a path nor a registered dataset (registered: {known}; "
                            f"registry {registry_file()}, {root_note()})")


def make(dataset: str) -> str:
    """Build the registry dataset ``dataset`` with its ``make`` command when its local copy is absent
    (progress shows as the command runs); returns the path ``resolve`` then gives. The command runs in
    the repository with this Python's scripts first on PATH and ``LDD_DATA_ROOT`` set to the root."""
    reg = entries()
    if dataset not in reg:
        known = ", ".join(sorted(reg)) or "none"
        raise ConfigError(f"--make builds a registry dataset: {dataset!r} is not one (registered: {known})")
    e = reg[dataset]
    local = local_path(e)
    if _is_dataset(local):
        log.info("dataset %r is already at %s: nothing to make", dataset, local)
        return str(local)
    if not e.make:
        raise ConfigError(f"--make: dataset {dataset!r} ({registry_file()}) has no make command"
                          f"{how_to_make(e)}")
    env = {**os.environ, "LDD_DATA_ROOT": str(data_root()),
           "PATH": os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")])}
    log.info("dataset %r: building %s with `%s` (in %s)", dataset, local, e.make, REPO)
    rc = subprocess.run(["bash", "-c", e.make], cwd=REPO, env=env).returncode
    if rc != 0:
        raise InputError(f"dataset {dataset!r}: `{e.make}` (in {REPO}) exited with status {rc}; "
                         f"run it again to go on (its steps resume)")
    if not _is_dataset(local):
        raise InputError(f"dataset {dataset!r}: `{e.make}` finished but left no dataset at {local}")
    return str(local)
