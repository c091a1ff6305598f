"""Parallel ingest: worker processes write datasets of their own, then one commit merges them.

Every parallel ingester (ttyrec recordings and nle.dataset databases, rollouts) shares this, on
either engine: local worker processes, or Ray tasks (``run_ray``, one machine or a cluster; its task
runner ``ray_map`` is also ``ldd-data label --engine ray``'s). Items
are split over workers,
each worker runs ``convert(writer, item) -> report entry`` into ``<out>/_workers/wNNN`` (a complete
dataset), entries stream back to the main process for its progress bar and report, and at the end
``TrajectoryWriter.absorb`` merges all worker datasets in one manifest commit.

How it fails (issue 11): ``open_run`` takes the dataset's writer lock for the whole run, so a
second run on the same dataset is refused, as two single writers are. Each worker talks to the
main process over a pipe of its own: the main loop waits on the pipes with a timeout and also
watches the processes, so a worker that raises or is killed is noticed; the others are told to
stop after their current item, everything committed by every worker is merged, and the run ends
with ``ParallelError`` naming the worker and its error. Workers watch their parent and exit when
it dies. Recovery (the next run, or the end of this one) is idempotent: a worker folder whose
sources are all in the dataset already (a kill after the merge commit, before the clean-up) is
simply removed, one still locked by a live worker of a killed run is waited for, then refused.
"""
from __future__ import annotations

import logging
import multiprocessing as mp
import os
import shutil
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Sequence
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any, Self

from .format.files import DatasetError, read_json
from .format.recovery import WriterLock
from .format.writer import TrajectoryWriter

log = logging.getLogger(__name__)

WORKERS_DIR = "_workers"
ENGINES = ("local", "ray")
POLL_S = 0.5  # how often the main loop checks on workers, and workers on their parent
STALE_WAIT_S = 10.0  # how long recovery waits for a killed run's worker to notice and exit
STOP_WAIT_S = 30.0  # how long a worker that was told to stop may take before it is terminated


class ParallelError(DatasetError):
    """A worker of a parallel run failed; what the other workers committed was merged."""


def known_sources(out: Path) -> frozenset[str]:
    """Source keys already committed in ``out`` (a worker's own writer cannot see them)."""
    m = Path(out) / "manifest.json"
    return frozenset(read_json(m)["sources"]) if m.exists() else frozenset()


def recover(out: Path, fields) -> int:
    """Merge worker datasets an interrupted run left in ``out/_workers``; returns the episodes merged.

    Idempotent: folders without a commit, and folders whose sources are all in ``out`` already,
    are removed; a folder sharing only some of its sources with ``out`` (never written by us) is
    removed with a warning, its other sources are converted again by the rerun. Takes ``out``'s
    writer lock (or shares it with the parallel run of this process that holds it)."""
    out = Path(out)
    root = out / WORKERS_DIR
    if not root.is_dir():
        return 0
    with WriterLock(out) as own:
        own.lend()  # the merging writer below opens out in this process
        have = known_sources(out)
        ready, locks = [], []
        try:
            for d in sorted(root.iterdir()):
                if not (d / "manifest.json").exists():
                    shutil.rmtree(d, ignore_errors=True)
                    continue
                locks.append(_take_worker_lock(d))
                srcs = set(read_json(d / "manifest.json")["sources"])
                if srcs and not srcs & have:
                    ready.append(d)
                    continue
                if srcs & have and not srcs <= have:
                    log.warning("%s: %d of its %d sources are already in %s; removed, the others are "
                                "converted again", d, len(srcs & have), len(srcs), out)
                shutil.rmtree(d, ignore_errors=True)  # nothing new in it (all merged, or empty)
            n = 0
            if ready:
                with TrajectoryWriter(out, fields=fields, name=out.name) as w:
                    n = w.absorb(*ready, remove=True)["episodes"]
        finally:
            for lock in locks:
                lock.release()
        shutil.rmtree(root, ignore_errors=True)
    return n


def _take_worker_lock(d: Path) -> WriterLock:
    """A worker folder's lock; a live worker of a killed run exits when it sees its parent gone."""
    lock = WriterLock(d)
    deadline = time.monotonic() + STALE_WAIT_S
    while True:
        try:
            lock.acquire()
            return lock
        except DatasetError:
            if time.monotonic() > deadline:
                raise DatasetError(f"{d}: still written by process {lock.holder()}, a worker of an "
                                   f"earlier run that did not exit; stop it and run again") from None
            time.sleep(0.1)


class ParallelRun:
    """One parallel ingest into ``out``: holds its writer lock from ``open_run`` until ``run`` ends
    (or ``close``); ``recovered`` and ``known`` are what an earlier run left and what is in."""

    def __init__(self, out: Path, fields):
        self.out, self.fields = Path(out), fields
        self.out.mkdir(parents=True, exist_ok=True)
        self._lock = WriterLock(self.out)
        self._lock.acquire()
        self._lock.lend()  # recovery and the merge open writers on out in this process
        try:
            # Opening a writer creates the (empty) dataset, refuses one with other fields before any
            # worker starts, and clears what a dead writer left in it.
            TrajectoryWriter(self.out, fields=fields, name=self.out.name).close()
            self.recovered = recover(self.out, fields)
            self.known = known_sources(self.out)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        self._lock.release()

    def __del__(self):
        if getattr(self, "_lock", None) is not None and self._lock.held:
            self._lock.release()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def run(self, chunks: Sequence[Sequence], convert: Callable[[TrajectoryWriter, Any], dict],
            problems: list[str] | None = None, engine: str = "local") -> Iterator[dict[str, Any]]:
        """Convert every item of ``chunks`` (one list per worker), yielding each report entry as it
        is done. A single chunk is written in this process, straight into ``out``. ``engine="ray"``:
        the items go to Ray tasks instead (``run_ray``; ``len(chunks)`` CPUs locally). The lock is
        released when this ends, however it ends."""
        try:
            if engine == "ray":
                yield from run_ray(chunks, self.out, self.fields, convert)
                return
            if engine != "local":
                raise ValueError(f"engine {engine!r}: use one of {', '.join(ENGINES)}")
            chunks = [list(c) for c in chunks if len(c)]
            if len(chunks) <= 1:
                with TrajectoryWriter(self.out, fields=self.fields, name=self.out.name) as w:
                    for item in (chunks[0] if chunks else []):
                        yield convert(w, item)
                return
            yield from _run_workers(chunks, self.out, self.fields, convert, problems)
        finally:
            self.close()


def ray_map(fn: Callable[..., Any], calls: Sequence[tuple], cpus: int, what: str, shared: Any = None
            ) -> Iterator[Any]:
    """``fn(*args)`` for every ``args`` of ``calls`` as Ray tasks of one CPU each, yielding each result as
    its task finishes (not in ``calls``' order). ``shared``: one object every task gets as its first
    argument, put into Ray's object store once (a labelling model, say). Locally ``ray.init`` starts a
    one-node cluster of ``cpus`` CPUs, shut down at the end; with ``RAY_ADDRESS`` set it joins that
    cluster; a Ray already running in this process is used as it is. A task that fails does not stop the
    others: their results are yielded, then ``ParallelError`` (``what``: a task failed) is raised.
    Every bulk job's Ray engine is this: ``run_ray`` (ingest) and ``ldd-data label``."""
    import ray  # optional (ldd[ray]): imported only when this engine runs
    if not calls:
        return
    started = False
    if not ray.is_initialized():
        ray.init(num_cpus=None if os.environ.get("RAY_ADDRESS") else max(1, cpus), include_dashboard=False,
                 log_to_driver=False, configure_logging=False)
        started = True
    remote = ray.remote(num_cpus=1, max_retries=0)(fn)
    try:
        head = (ray.put(shared),) if shared is not None else ()
        pending = [remote.remote(*head, *args) for args in calls]
        failure = None
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            try:
                result = ray.get(done[0])
            except ray.exceptions.RayError as e:   # the others finish; the caller keeps their work
                log.debug("a Ray task of %s failed: %s", what, e)
                failure = failure or e
                continue
            yield result
        if failure is not None:
            # the task's own exception, in one line (Ray's message carries the remote traceback)
            cause = getattr(failure, "cause", None)
            said = f"{type(cause).__name__}: {cause}" if isinstance(cause, BaseException) else \
                str(failure).strip().splitlines()[-1]
            raise ParallelError(f"{what}: a Ray task failed: {said}")
    finally:
        if started:
            ray.shutdown()


def run_ray(chunks: Sequence[Sequence], out: Path, fields, convert: Callable[[TrajectoryWriter, Any], dict],
            tasks_per_cpu: int = 4) -> Iterator[dict[str, Any]]:
    """The same conversion on Ray, for corpora that want a cluster: the items become Ray tasks of a
    few items each (``tasks_per_cpu`` per CPU, so fast and slow items even out), each writing a
    dataset of its own under ``<out>/_workers/``; entries come back as tasks finish, and the run ends
    with the merge of every task's dataset (``recover``), as the local engine does. Locally
    ``ray.init`` starts a one-node cluster with one CPU per chunk; with ``RAY_ADDRESS`` set it joins
    that cluster, whose every node must see ``out`` at the same path (shared storage). A task that
    fails ends the run with ``ParallelError`` after what the others committed is merged."""
    import uuid
    items = [it for c in chunks for it in c]
    if not items:
        return
    cpus = max(1, len([c for c in chunks if len(c)]))
    workdir = out / WORKERS_DIR

    def task(batch: list, path: str) -> list[dict[str, Any]]:
        with TrajectoryWriter(path, fields=fields, name=os.path.basename(path)) as w:
            return [convert(w, it) for it in batch]

    size = max(1, len(items) // (tasks_per_cpu * cpus))
    calls = [(items[i:i + size], str(workdir / f"ray-{uuid.uuid4().hex[:12]}"))
             for i in range(0, len(items), size)]
    try:
        for entries in ray_map(task, calls, cpus, str(out)):
            yield from entries
    except ParallelError:
        recover(out, fields)   # what the other tasks committed
        raise
    recover(out, fields)


def open_run(out: Path, fields) -> ParallelRun:
    """Take ``out``'s writer lock, merge what an interrupted run left; then call ``.run``."""
    return ParallelRun(out, fields)


def run(chunks: Sequence[Sequence], out: Path, fields, convert: Callable[[TrajectoryWriter, Any], dict],
        problems: list[str] | None = None) -> Iterator[dict[str, Any]]:
    """``open_run(out, fields).run(chunks, convert, problems)`` (the lock is taken on first ``next``)."""
    yield from open_run(out, fields).run(chunks, convert, problems)


# ---------------------------------------------------------------------------------------- workers
def _watch_parent(parent: int) -> None:
    def watch():
        while os.getppid() == parent:
            time.sleep(POLL_S / 2)
        os._exit(3)  # the main process is gone: nobody will merge or read what comes next

    threading.Thread(target=watch, name="ldd-parent-watch", daemon=True).start()


def _work(items, path: str, fields, convert, conn: Connection, parent: int) -> None:
    _watch_parent(parent)
    try:
        with TrajectoryWriter(path, fields=fields, name=Path(path).name) as w:
            for item in items:
                if conn.poll() and conn.recv() == "stop":
                    break
                conn.send(("entry", convert(w, item)))
        conn.send(("done", None))
    except BaseException as e:  # noqa: BLE001 - reported to the main process, which raises it
        try:
            conn.send(("error", f"{type(e).__name__}: {e}", traceback.format_exc()))
        except OSError:
            pass
        raise SystemExit(1) from None


def _describe_exit(p) -> str:
    code = p.exitcode
    if code is None:
        return "is unresponsive"
    if code < 0:
        return f"was killed by signal {-code}"
    return f"exited with code {code} without a report"


def _run_workers(chunks: list[list], out: Path, fields, convert, problems) -> Iterator[dict[str, Any]]:
    ctx = mp.get_context("fork")  # workers inherit the imported modules; no torch is loaded here
    workers: dict[Connection, tuple[int, Any]] = {}
    for i, chunk in enumerate(chunks):
        mine, theirs = ctx.Pipe(duplex=True)
        p = ctx.Process(target=_work, args=(chunk, str(out / WORKERS_DIR / f"w{i:03d}"), fields, convert,
                                            theirs, os.getpid()), daemon=False)
        p.start()
        theirs.close()  # only the worker holds its end: its death closes the pipe
        workers[mine] = (i, p)
    failures: list[str] = []
    live = dict(workers)

    def stop_others():
        for c in live:
            try:
                c.send("stop")
            except OSError:
                pass

    finished = False
    try:
        while live:
            for c in wait(list(live), timeout=POLL_S):
                i, p = live[c]
                try:
                    msg = c.recv()
                except (EOFError, OSError):
                    msg = ("died",)
                if msg[0] == "entry":
                    yield msg[1]
                    continue
                del live[c]
                if msg[0] == "error":
                    log.debug("worker %d (pid %d) failed:\n%s", i, p.pid, msg[2])
                    failures.append(f"worker {i} (pid {p.pid}) failed: {msg[1]}")
                elif msg[0] == "died":
                    p.join(5.0)  # its pipe closed as it exited
                    failures.append(f"worker {i} (pid {p.pid}) {_describe_exit(p)}")
                if msg[0] != "done":
                    stop_others()
            for c, (i, p) in list(live.items()):
                # A pipe closes when its worker dies; this catches a worker gone without it closing.
                if not p.is_alive() and not c.poll():
                    del live[c]
                    failures.append(f"worker {i} (pid {p.pid}) {_describe_exit(p)}")
                    stop_others()
        finished = True
    finally:
        if not finished:  # interrupted from outside (Ctrl-C, the caller stopped): stop the workers
            stop_others()
        _reap([p for _, p in workers.values()], STOP_WAIT_S if finished else 5.0)
        for c in workers:
            c.close()
    for _, p in workers.values():
        if p.exitcode not in (0, None) and problems is not None and not failures:
            problems.append(f"worker {p.pid} exited with code {p.exitcode}")
    recover(out, fields)  # everything the workers committed, failed ones included
    if failures:
        if problems is not None:
            problems.extend(failures)
        raise ParallelError(f"{out}: " + "; ".join(failures)
                            + " (the other workers' committed work is merged; run again to finish)")


def _reap(procs, grace: float) -> None:
    """Join every worker; those still running after ``grace`` seconds are terminated, then killed."""
    deadline = time.monotonic() + grace
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))
    for p in procs:
        if p.is_alive():
            p.terminate()
            p.join(2.0)
        if p.is_alive():
            p.kill()
            p.join()


def split_by_size(items: Sequence, sizes: Iterable[int], workers: int) -> list[list]:
    """Largest first, each to the least loaded worker; each worker keeps the items' order."""
    loads = [[0, []] for _ in range(max(1, workers))]
    for size, i in sorted(zip(sizes, range(len(items))), reverse=True):
        k = min(range(len(loads)), key=lambda j: loads[j][0])
        loads[k][0] += size
        loads[k][1].append(i)
    return [[items[i] for i in sorted(idx)] for _, idx in loads if idx]
