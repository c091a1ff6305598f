"""What makes a dataset directory safe to write again after a crash: the one-writer lock (a
dead writer's lock is taken over) and the clean-up of what a dead writer left behind (shards the
manifest does not list, staging folders), plus the statistics of a resumed dataset, rebuilt from
its shards. Split from the writer because none of it is about writing new steps.
"""
from __future__ import annotations

import fcntl
import os
import shutil
from pathlib import Path
from typing import Any, Self

from . import statistics as st
from .files import DatasetError, read_json
from .manifest import MANIFEST, SHARDS, shard_dir_name
from .schema import FieldSpec

STAGING = "_staging"  # shards being written; never part of a dataset


_HELD: list[WriterLock] = []  # locks this process holds (a forked child drops its copies)


def _forget_in_child() -> None:
    # A forked child (a parallel worker, a data-loader process) must not hold its parent's locks:
    # closing our copy of the descriptor leaves the parent's lock in place, and the child, should
    # it outlive the parent, does not keep the dataset locked.
    for lock in _HELD:
        if lock._fd is not None:
            try:
                os.close(lock._fd)
            except OSError:
                pass
        lock._fd, lock.held, lock._lent = None, False, False
    _HELD.clear()


os.register_at_fork(after_in_child=_forget_in_child)


class WriterLock:
    """One writer per dataset directory: an exclusive ``flock`` on ``.writer.lock``, which holds the
    writer's pid for messages. The kernel drops the lock when its process dies however it dies, so a
    dead writer's lock is simply taken over, and a pid that was reused cannot keep a dataset locked.

    A lock can be ``lend``-ed: a parallel run holds its dataset's lock for the whole run and the
    writers it opens on that directory in the same process (recovery, the merge) share it."""

    def __init__(self, root: Path):
        self.path = Path(os.path.abspath(root)) / ".writer.lock"
        self.held = False
        self._fd: int | None = None
        self._lent = False
        self._borrowed: WriterLock | None = None

    def holder(self) -> int | None:
        """The pid written in the lock file, if any."""
        try:
            return int(self.path.read_text().strip() or 0) or None
        except (OSError, ValueError):
            return None

    def busy(self) -> bool:
        """True when some process holds this lock now (takes nothing, creates nothing)."""
        try:
            fd = os.open(self.path, os.O_RDONLY)
        except FileNotFoundError:
            return False
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        finally:
            os.close(fd)
        return False

    def acquire(self) -> None:
        if self.held:
            raise DatasetError(f"{self.path}: this lock is already held")
        for lock in _HELD:
            if lock._lent and lock.path == self.path:
                self._borrowed, self.held = lock, True
                return
        for _ in range(10):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                pid = self.holder()
                raise DatasetError(f"{self.path}: dataset is being written by "
                                   f"{f'process {pid}' if pid else 'another process'}") from None
            except BaseException:
                os.close(fd)
                raise
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if not same:  # the file was removed by a releasing writer after we opened it: retry
                os.close(fd)
                continue
            os.ftruncate(fd, 0)
            os.write(fd, str(os.getpid()).encode())
            self._fd, self.held = fd, True
            _HELD.append(self)
            return
        raise DatasetError(f"{self.path}: could not take the writer lock")

    def lend(self) -> None:
        """Let writers of this process on the same directory share this (held) lock."""
        self._lent = True

    def release(self) -> None:
        if not self.held:
            return
        self.held = False
        if self._borrowed is not None:
            self._borrowed = None
            return
        if self in _HELD:
            _HELD.remove(self)
        self._lent = False
        self.path.unlink(missing_ok=True)  # before unlocking: a waiting opener sees a fresh file
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> Self:
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def remove_orphans(root: Path, manifest: dict[str, Any]) -> None:
    """Delete shard folders ``manifest`` does not list and staging (a dead writer's)."""
    listed = {shard_dir_name(s["id"]) for s in manifest["shards"]}
    for d in (root / SHARDS, root / STAGING):
        if d.is_dir():
            for child in d.iterdir():
                if d.name == STAGING or child.name not in listed:
                    shutil.rmtree(child, ignore_errors=True)
    remove_empty_staging(root)


def remove_empty_staging(root: Path) -> None:
    """Staging exists only while a shard is written: no empty ``_staging/`` is left in a dataset."""
    try:
        (root / STAGING).rmdir()
    except OSError:  # absent, or a shard is being staged
        pass


def remove_skeleton(root: Path) -> None:
    """What a writer that created ``root`` and never committed leaves: the empty manifest, shard
    folders no manifest lists, staging. Called with the writer lock held (the lock file goes with
    its release), so a failed first run leaves no dataset that looks like one."""
    for d in (root / SHARDS, root / STAGING):
        shutil.rmtree(d, ignore_errors=True)
    (root / MANIFEST).unlink(missing_ok=True)


def load_stats(root: Path, manifest: dict[str, Any], fields: list[FieldSpec]) -> dict[str, Any]:
    """The running statistics of a resumed dataset: its shards' ``stats.json`` merged. A shard's
    numeric entries from before the stable moments (only ``sum``, ``sumsq``) are read as they are:
    the merge derives their moments (``statistics.moments``)."""
    total = st.empty_dataset_stats(fields)
    for sh in manifest["shards"]:
        shard_stats = read_json(root / SHARDS / shard_dir_name(sh["id"]) / "stats.json")
        total = st.merge_dataset_stats(total, shard_stats)
    return total
