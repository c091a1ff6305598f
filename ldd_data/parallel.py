"""Parallel ingest: worker processes write datasets of their own, then one commit merges them.

Every parallel ingester (ttyrec recordings, rollouts) shares this: items are split over workers,
each worker runs ``convert(writer, item) -> report entry`` into ``<out>/_workers/wNNN`` (a complete
dataset), entries stream back to the main process for its progress bar and report, and at the end
``TrajectoryWriter.absorb`` merges all worker datasets in one manifest commit. A run interrupted
before the merge leaves worker datasets that ``recover`` merges on the next run.
"""
from __future__ import annotations

import multiprocessing as mp
import shutil
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

from .format.files import read_json
from .format.writer import TrajectoryWriter

WORKERS_DIR = "_workers"


def recover(out: Path, fields) -> int:
    """Merge worker datasets an interrupted run left in ``out/_workers``; returns the episodes merged."""
    root = out / WORKERS_DIR
    n = 0
    if root.is_dir():
        ready = []
        for d in sorted(root.iterdir()):
            if (d / "manifest.json").exists():
                (d / ".writer.lock").unlink(missing_ok=True)  # its process is gone
                ready.append(d)
            else:
                shutil.rmtree(d, ignore_errors=True)
        if ready:
            with TrajectoryWriter(out, fields=fields, name=out.name) as w:
                n = w.absorb(*ready, remove=True)["episodes"]
        shutil.rmtree(root, ignore_errors=True)
    return n


def known_sources(out: Path) -> frozenset[str]:
    """Source keys already committed in ``out`` (a worker's own writer cannot see them)."""
    m = out / "manifest.json"
    return frozenset(read_json(m)["sources"]) if m.exists() else frozenset()


def _work(items, path: str, fields, convert, queue) -> None:
    with TrajectoryWriter(path, fields=fields, name=Path(path).name) as w:
        for item in items:
            queue.put(convert(w, item))
    queue.put(None)


def run(chunks: Sequence[Sequence], out: Path, fields, convert: Callable[[TrajectoryWriter, Any], dict],
        problems: list[str] | None = None) -> Iterator[dict[str, Any]]:
    """Convert every item of ``chunks`` (one list per worker) into dataset ``out``, yielding each
    report entry as it is done. One chunk is written in this process, straight into ``out``."""
    chunks = [list(c) for c in chunks if len(c)]
    if len(chunks) <= 1:
        with TrajectoryWriter(out, fields=fields, name=out.name) as w:
            for item in (chunks[0] if chunks else []):
                yield convert(w, item)
        return
    ctx = mp.get_context("fork")  # workers inherit the imported modules; no torch is loaded here
    queue = ctx.Queue()
    procs = []
    for i, chunk in enumerate(chunks):
        p = ctx.Process(target=_work, args=(chunk, str(out / WORKERS_DIR / f"w{i:03d}"), fields, convert, queue))
        p.start()
        procs.append(p)
    done = 0
    while done < len(procs):
        e = queue.get()
        if e is None:
            done += 1
        else:
            yield e
    for p in procs:
        p.join()
        if p.exitcode != 0 and problems is not None:
            problems.append(f"worker {p.pid} exited with code {p.exitcode}")
    recover(out, fields)


def split_by_size(items: Sequence, sizes: Iterable[int], workers: int) -> list[list]:
    """Largest first, each to the least loaded worker; each worker keeps the items' order."""
    loads = [[0, []] for _ in range(max(1, workers))]
    for size, i in sorted(zip(sizes, range(len(items))), reverse=True):
        k = min(range(len(loads)), key=lambda j: loads[j][0])
        loads[k][0] += size
        loads[k][1].append(i)
    return [[items[i] for i in sorted(idx)] for _, idx in loads if idx]
