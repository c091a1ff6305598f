"""Parallel ingest fails cleanly (issue 11, item 2): a worker killed or raising, the main process
killed, two runs at once, a kill between the merge commit and the clean-up. Each run is a real
``ingest rollouts --workers 3`` (rtfm, a few episodes) in a subprocess, with the fault injected
by patching the episode converter (which the forked workers inherit); every wait has a timeout,
so a regression fails instead of hanging. Each case ends with: a valid dataset, no live process
of the run, and a rerun that gives exactly the uninterrupted run's episodes."""
from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

import ldd_data
from ldd_data.validate import validate
from ldd_envs.rollouts import ingest_rollouts

EPISODES, WORKERS = 12, 3  # worker k converts episodes k, k+3, k+6, k+9

# Runs one ingest; argv: out, fault, the episode the fault hits. Every process that converts an
# episode appends its pid to <out>.pids (the main process first), so the test can look for survivors.
DRIVER = r"""
import os, shutil, signal, sys, time
from pathlib import Path
out, fault, at = sys.argv[1], sys.argv[2], int(sys.argv[3])
pids = Path(out + ".pids")
with open(pids, "a") as f:
    f.write(f"{os.getpid()}\n")
from ldd_data.format.files import DatasetError, read_json
from ldd_envs import rollouts
real_convert, real_rmtree = rollouts._convert, shutil.rmtree

def convert(w, index, **kw):
    with open(pids, "a") as f:
        f.write(f"{os.getpid()}\n")
    if index == at:
        if fault == "worker-kill":
            os.kill(os.getpid(), signal.SIGKILL)
        if fault == "worker-raise":
            raise OSError(28, "No space left on device (injected)")
        if fault == "main-kill":
            os.kill(os.getppid(), signal.SIGKILL)
            time.sleep(120)  # a long item: this worker must notice its parent is gone by itself
    if fault == "slow":
        time.sleep(0.4)
    return real_convert(w, index, **kw)

def rmtree(path, *a, **k):
    # The kill between the merge commit and the clean-up: the first worker folder removed after
    # the dataset's manifest lists all of its sources.
    p = Path(path)
    if fault == "kill-after-merge" and p.parent.name == "_workers" and (p / "manifest.json").exists():
        mine = set(read_json(p / "manifest.json")["sources"])
        if mine and mine <= set(read_json(Path(out) / "manifest.json")["sources"]):
            os.kill(os.getpid(), signal.SIGKILL)
    return real_rmtree(path, *a, **k)

rollouts._convert, shutil.rmtree = convert, rmtree
try:
    r = rollouts.ingest_rollouts("rtfm-s1-v0", out, EPISODES, workers=WORKERS, progress=False)
except DatasetError as e:
    print(f"Error: {e}", file=sys.stderr)
    sys.exit(1)
print(r["summary"]["ok"], r["summary"]["skipped"])
""".replace("EPISODES", str(EPISODES)).replace("WORKERS", str(WORKERS))


def _start(out: Path, fault: str = "none", at: int = -1) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", DRIVER, str(out), fault, str(at)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=out.parent)


def _ingest(out: Path, fault: str = "none", at: int = -1, timeout: float = 90) -> subprocess.CompletedProcess:
    p = _start(out, fault, at)
    try:
        so, se = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        _kill_all(out, p)
        pytest.fail(f"ingest with fault {fault!r} hung (> {timeout} s)")
    return subprocess.CompletedProcess(p.args, p.returncode, so, se)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        return Path(f"/proc/{pid}/stat").read_bytes().rsplit(b")", 1)[1].split()[0] != b"Z"
    except (OSError, IndexError):
        return False


def _pids(out: Path) -> set[int]:
    f = Path(str(out) + ".pids")
    return {int(x) for x in f.read_text().split()} if f.exists() else set()


def _kill_all(out: Path, p: subprocess.Popen | None = None) -> None:
    for pid in _pids(out) | ({p.pid} if p else set()):
        if _alive(pid):
            os.kill(pid, 9)


def _none_left(out: Path, within: float = 10.0) -> None:
    """Every process of the run is gone within ``within`` seconds (killed after, so none leaks)."""
    deadline = time.monotonic() + within
    while (left := sorted(p for p in _pids(out) if _alive(p))) and time.monotonic() < deadline:
        time.sleep(0.1)
    _kill_all(out)
    assert not left, f"processes of the run still alive {within} s after it ended: {left}"


def _content(path: Path) -> dict[str, tuple[int, str]]:
    """source key -> (length, hash of the episode's symbols): the run's episodes, order aside."""
    ds = ldd_data.open(path)
    out = {}
    for e in ds.episode_ids():
        info = ds.episode_info(e)
        out[info["source_sha256"]] = (info["length"],
                                      hashlib.sha256(ds.episode(e)["symbols"].tobytes()).hexdigest())
    return out


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict[str, tuple[int, str]]:
    out = tmp_path_factory.mktemp("ref") / "ds"
    ingest_rollouts("rtfm-s1-v0", out, EPISODES, workers=1, progress=False)
    return _content(out)


def _rerun_is_exact(out: Path, reference) -> None:
    r = _ingest(out)
    assert r.returncode == 0, r.stderr[-2000:]
    rep = validate(out)
    assert rep.ok, rep.problems
    assert not (out / "_workers").exists()
    assert _content(out) == reference
    _none_left(out)


def test_a_worker_killed_ends_the_run_with_the_error(tmp_path, reference):
    out = tmp_path / "ds"
    r = _ingest(out, "worker-kill", at=4)  # worker 1, its second episode
    assert r.returncode == 1 and "killed by signal 9" in r.stderr, r.stderr[-2000:]
    _none_left(out)
    rep = validate(out)
    assert rep.ok and not (out / "_workers").exists(), rep.problems
    got = _content(out)
    assert 1 <= len(got) < EPISODES and all(reference[k] == v for k, v in got.items())
    _rerun_is_exact(out, reference)


def test_a_worker_raising_ends_the_run_after_merging_the_others(tmp_path, reference):
    out = tmp_path / "ds"
    r = _ingest(out, "worker-raise", at=4)
    assert r.returncode == 1, r.stderr[-2000:]
    assert "worker 1" in r.stderr and "No space left on device (injected)" in r.stderr
    assert "merged" in r.stderr
    _none_left(out)
    rep = validate(out)
    assert rep.ok and not (out / "_workers").exists(), rep.problems
    got = _content(out)
    # the failing worker's episode before the error is kept, as is the others' committed work
    assert reference and 2 <= len(got) < EPISODES and all(reference[k] == v for k, v in got.items())
    _rerun_is_exact(out, reference)


def test_the_main_process_killed_leaves_no_worker_behind(tmp_path, reference):
    out = tmp_path / "ds"
    r = _ingest(out, "main-kill", at=4)  # worker 1 kills the main process, then works on "forever"
    assert r.returncode == -9
    _none_left(out, within=10.0)
    rep = validate(out)  # what the workers had written is not part of the dataset, and validate says so
    assert not rep.ok and any("_workers" in p and "interrupted parallel run" in p for p in rep.problems)
    _rerun_is_exact(out, reference)


def test_a_rerun_while_a_killed_runs_workers_still_live_does_not_hang(tmp_path, reference):
    out = tmp_path / "ds"
    r = _ingest(out, "main-kill", at=4)
    assert r.returncode == -9
    _rerun_is_exact(out, reference)  # at once: the workers may still be on their way out


def test_two_parallel_runs_at_once_the_second_refuses(tmp_path, reference):
    out = tmp_path / "ds"
    first = _start(out, "slow")
    try:
        deadline = time.monotonic() + 60
        while len(_pids(out)) < 2 and time.monotonic() < deadline:  # a worker has begun
            time.sleep(0.05)
        assert first.poll() is None
        second = _ingest(tmp_path / "ds", timeout=60)
        assert second.returncode == 1 and "being written by process" in second.stderr, second.stderr[-2000:]
        _, se = first.communicate(timeout=90)
    except BaseException:
        _kill_all(out, first)
        raise
    assert first.returncode == 0, se[-2000:]
    assert validate(out).ok and _content(out) == reference
    _none_left(out)
    _rerun_is_exact(out, reference)


def test_a_kill_between_the_merge_commit_and_the_clean_up(tmp_path, reference):
    out = tmp_path / "ds"
    r = _ingest(out, "kill-after-merge")
    assert r.returncode == -9
    _none_left(out)
    assert (out / "_workers").is_dir() and _content(out) == reference  # merged, not cleaned up
    rep = validate(out)
    assert not rep.ok and any("_workers" in p for p in rep.problems)
    _rerun_is_exact(out, reference)  # the leftover folders hold nothing new: removed, nothing redone


HOLDER = r"""
import sys, time
from ldd_data import TrajectoryWriter
from ldd_envs import make
with TrajectoryWriter(sys.argv[1], fields=make("rtfm-s1-v0").fields):
    print("holding", flush=True)
    time.sleep(60)
"""


def test_recovery_refuses_a_worker_folder_a_live_process_still_writes(tmp_path, monkeypatch):
    """A stale worker that does not exit (stopped, say) is waited for, then refused: never robbed
    of its lock, never merged while it writes."""
    from ldd_data import parallel

    out = tmp_path / "ds"
    ingest_rollouts("rtfm-s1-v0", out, 2, workers=1, progress=False)
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(out / "_workers" / "w000")],
                              stdout=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        assert holder.stdout.readline().strip() == "holding"
        monkeypatch.setattr(parallel, "STALE_WAIT_S", 0.5, raising=False)
        with pytest.raises(ldd_data.DatasetError, match=rf"w000: still written by process {holder.pid}"):
            ingest_rollouts("rtfm-s1-v0", out, 4, workers=2, progress=False)
        assert (out / "_workers" / "w000" / ".writer.lock").exists()
    finally:
        holder.kill()
        holder.wait(10)
    r = ingest_rollouts("rtfm-s1-v0", out, 4, workers=2, progress=False)["summary"]
    assert r["ok"] == 2 and r["skipped"] == 2 and validate(out).ok and not (out / "_workers").exists()


# The same pool under `ingest ttyrec --workers 2`: the six public-server recordings NLE ships.
TTY_DRIVER = r"""
import os, signal, sys, time
from pathlib import Path
src, out, fault, at = sys.argv[1:5]
pids = Path(out + ".pids")
with open(pids, "a") as f:
    f.write(f"{os.getpid()}\n")
from ldd_data.sources.nethack import recordings
real = recordings._convert

def convert(w, game, *a, **k):
    with open(pids, "a") as f:
        f.write(f"{os.getpid()}\n")
    if game.parts[0].name.startswith(at):
        if fault == "worker-raise":
            raise OSError(28, "No space left on device (injected)")
        if fault == "main-kill":
            os.kill(os.getppid(), signal.SIGKILL)
            time.sleep(120)
    return real(w, game, *a, **k)

recordings._convert = convert
try:
    r = recordings.ingest_ttyrec([src], out, workers=2, progress=False)
except Exception as e:
    print(f"Error: {type(e).__name__}: {e}", file=sys.stderr)
    sys.exit(1)
print(r["summary"]["ok"])
"""
RECORDINGS = Path(__import__("nle").__file__).parent / "tests"


def _tty(tmp_path, out, fault="none", at="-"):
    src = tmp_path / "rec"
    if not src.exists():
        src.mkdir()
        for p in sorted(RECORDINGS.glob("20*.ttyrec.bz2")):
            (src / p.name).write_bytes(p.read_bytes())
    p = subprocess.Popen([sys.executable, "-c", TTY_DRIVER, str(src), str(out), fault, at],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        so, se = p.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        _kill_all(out, p)
        pytest.fail(f"ingest ttyrec with fault {fault!r} hung")
    return subprocess.CompletedProcess(p.args, p.returncode, so, se)


def _tty_content(path):
    ds = ldd_data.open(path)
    return {ds.episode_info(e)["source_sha256"]:
            hashlib.sha256(ds.episode(e)["tty_chars"].tobytes()).hexdigest()
            for e in ds.episode_ids()}


@pytest.mark.parametrize("fault", ["worker-raise", "main-kill"])
def test_ttyrec_workers_fail_cleanly_too(tmp_path, fault):
    ref = _tty(tmp_path, tmp_path / "ref")
    assert ref.returncode == 0 and ref.stdout.split() == ["6"], ref.stderr[-2000:]
    out = tmp_path / "ds"
    r = _tty(tmp_path, out, fault, at="2017")
    if fault == "worker-raise":
        assert r.returncode == 1 and "No space left on device (injected)" in r.stderr, r.stderr[-2000:]
        assert validate(out).ok and not (out / "_workers").exists()
    else:
        assert r.returncode == -9
    _none_left(out)
    again = _tty(tmp_path, out)
    assert again.returncode == 0, again.stderr[-2000:]
    assert validate(out).ok and not (out / "_workers").exists()
    assert _tty_content(out) == _tty_content(tmp_path / "ref") and len(_tty_content(out)) == 6
    _none_left(out)
