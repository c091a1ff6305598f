"""What makes a dataset directory safe to write again after a crash: the one-writer lock (a
dead writer's lock is taken over) and the clean-up of what a dead writer left behind (shards the
manifest does not list, staging folders), plus the statistics of a resumed dataset, rebuilt from
its shards. Split from the writer because none of it is about writing new steps.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

from . import statistics as st
from .files import DatasetError, read_json
from .manifest import SHARDS, shard_dir_name
from .schema import FieldSpec

STAGING = "_staging"  # shards being written; never part of a dataset


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class WriterLock:
    """One writer per dataset directory; a lock left by a dead process is taken over."""

    def __init__(self, root: Path):
        self.path = root / ".writer.lock"
        self.held = False

    def acquire(self) -> None:
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                try:
                    pid = int(self.path.read_text().strip() or 0)
                except (OSError, ValueError):
                    pid = 0
                if pid and _pid_alive(pid):
                    raise DatasetError(f"{self.path}: dataset is being written by process {pid}") from None
                self.path.unlink(missing_ok=True)
                continue
            with os.fdopen(fd, "w") as f:
                f.write(str(os.getpid()))
            self.held = True
            return
        raise DatasetError(f"{self.path}: could not take the writer lock")

    def release(self) -> None:
        if self.held:
            self.path.unlink(missing_ok=True)
            self.held = False


def remove_orphans(root: Path, manifest: dict[str, Any]) -> None:
    """Delete shard folders ``manifest`` does not list and everything in staging (a dead writer's)."""
    listed = {shard_dir_name(s["id"]) for s in manifest["shards"]}
    for d in (root / SHARDS, root / STAGING):
        if d.is_dir():
            for child in d.iterdir():
                if d.name == STAGING or child.name not in listed:
                    shutil.rmtree(child, ignore_errors=True)


def load_stats(root: Path, manifest: dict[str, Any], fields: list[FieldSpec]) -> dict[str, Any]:
    """The running statistics of a resumed dataset: its shards' ``stats.json`` merged."""
    total = st.empty_dataset_stats(fields)
    for sh in manifest["shards"]:
        shard_stats = read_json(root / SHARDS / shard_dir_name(sh["id"]) / "stats.json")
        total = st.merge_dataset_stats(total, shard_stats)
    return total
