"""End-to-end ttyrec ingest speed against NLE's converter, on the same files in the same run.

    python benchmarks/ttyrec_ingest.py [--games 24] [--max-steps 3000] [--out bench-out/ttyrec_ingest]
                                       [--baseline /path/to/other/checkout]

Corpus: games recorded here with NLE (`ldd-data record nethack`, walking policy) plus the public-server
recordings that ship in the nle wheel (read in place). Figures, frames per second on this machine:
  nle_decode          nle.dataset.Converter, decode only (no language, no writing), one process
  ours_decode         our decoder alone (ldd_data.sources.ttyrec.decode), one process
  ingest_1_worker     `ldd-data ingest ttyrec` end to end: hashing, decoding, language fields, writing,
                      commits.
                      One worker process uses helper threads where the work releases the GIL: the next
                      game's decompression, compressing / counting the dense arrays and encoding
                      Parquet while the text statistics are computed
  ingest_2_workers    the same with --workers 2 (includes the merge)
  ingest_1_worker_one_thread   ingest_1_worker with its helper threads off (threads=False,
                      `--no-threads`): all in one thread, as NLE's decode
  ingest_1_worker_baseline     with --baseline DIR: ingest_1_worker of the code in DIR (another
                      checkout) and of this checkout, each in a fresh subprocess after one untimed
                      ingest there, in the same rounds (their ratio is the speed-up)
The headline is time against time for the same files: ingest_1_worker's seconds against NLE's decode
(target >= 1.5). Frames/s ratios are printed too, but the engines count frames differently on NLE's
own v2/v3 files (NLE: one frame per keypress; ours: one per terminal-output record, more of them).
Rounds interleave every measurement and each figure is its best round. The last line is one JSON object.
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
NLE_TESTS = Path(__import__("nle").__file__).parent / "tests"
PUBLIC = sorted(NLE_TESTS.glob("20*.ttyrec.bz2"))


def nle_decode(files: list[tuple[Path, int]], seq: int = 4096) -> int:
    from nle.dataset import Converter
    chars = np.zeros((seq, 24, 80), np.uint8)
    colors = np.zeros((seq, 24, 80), np.int8)
    cursors = np.zeros((seq, 2), np.int16)
    timestamps = np.zeros(seq, np.int64)
    actions = np.zeros(seq, np.uint8)
    scores = np.zeros(seq, np.int32)
    frames = 0
    for path, version in files:
        conv = Converter(24, 80, version)
        conv.load_ttyrec(str(path))
        while True:
            remaining = conv.convert(chars, colors, cursors, timestamps, actions, scores)
            frames += seq - remaining
            if remaining:
                break
    return frames


def ours_decode(files: list[Path]) -> int:
    from ldd_data.sources.ttyrec import decode
    return sum(len(b) for f in files for b in decode([f], batch_size=1024))


# Run in a subprocess on the code of another checkout (--baseline): one untimed ingest, then one timed.
BASELINE_RUN = """
import json, shutil, sys, time
from pathlib import Path
from ldd_data.sources.nethack.recordings import ingest_ttyrec
srcs, out = [Path(p) for p in json.loads(sys.argv[1])], Path(sys.argv[2])
for _ in range(2):
    shutil.rmtree(out, ignore_errors=True)
    cpu = time.process_time()
    r = ingest_ttyrec(srcs, out, progress=False)
    cpu = time.process_time() - cpu
assert r["summary"]["failed"] == 0
print(r["summary"]["seconds"], cpu)
"""


def baseline_seconds(code: str, sources: list[Path], out: Path) -> tuple[float, float]:
    """(wall seconds, CPU seconds of all its threads) of one ingest by the checkout at ``code``."""
    env = {**os.environ, "PYTHONPATH": code}
    # -P: `python -c` would put the working directory first on sys.path, ahead of PYTHONPATH, and
    # so import this checkout's package when the benchmark runs from its root (as documented)
    res = subprocess.run([sys.executable, "-P", "-c", BASELINE_RUN, json.dumps([str(p) for p in sources]),
                          str(out)], env=env, capture_output=True, text=True, check=True)
    wall, cpu = res.stdout.split()[-2:]
    return float(wall), float(cpu)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--games", type=int, default=24)
    ap.add_argument("--max-steps", type=int, default=3000)
    ap.add_argument("--repeat", type=int, default=3,
                    help="interleaved rounds of every measurement; each figure is its best round")
    ap.add_argument("--out", default="bench-out/ttyrec_ingest")
    ap.add_argument("--baseline", default=None,
                    help="a checkout of another version: its ingest_1_worker is timed in the same rounds")
    args = ap.parse_args()
    from ldd_data.sources.nethack.record import record
    from ldd_data.sources.nethack.recordings import ingest_ttyrec
    from ldd_data.sources.ttyrec import detect

    out = Path(args.out)
    corpus = out / "corpus"
    if not corpus.is_dir() or len(list(corpus.glob("*.ttyrec3.bz2"))) != args.games:
        shutil.rmtree(corpus, ignore_errors=True)
        print(f"recording {args.games} games ...", flush=True)
        record(corpus, args.games, "walk", 0, args.max_steps, progress=False)
    nle_files = sorted(corpus.glob("*.ttyrec3.bz2"))
    files = nle_files + PUBLIC
    versions = [(f, detect(f).version) for f in files]
    mb = sum(f.stat().st_size for f in files) / 1e6
    print(f"corpus: {len(nle_files)} NLE games + {len(PUBLIC)} public-server files, {mb:.1f} MB compressed",
          flush=True)

    def timed(fn):
        t, c = time.perf_counter(), time.process_time()
        r = fn()
        return time.perf_counter() - t, r, time.process_time() - c

    nle_decode(versions[:1])  # warm up imports
    # One untimed ingest first: it loads the compiled kernels (as the decode runs above do for
    # theirs) and grows the process's heap, so every timed run below starts from the same state.
    warm = out / "ds-warm-up"
    shutil.rmtree(warm, ignore_errors=True)
    ingest_ttyrec([corpus] + PUBLIC, warm, progress=False)
    shutil.rmtree(warm, ignore_errors=True)
    # Rounds interleave every measurement and each keeps its best round, so load from other
    # processes on the machine skews no side more than another.
    t_nle = t_dec = float("inf")
    sub = {"baseline": float("inf"), "here": float("inf")}
    cpu = {k: float("inf") for k in ("nle", 1, "1-one-thread", "baseline", "here")}
    runs: dict = {}
    for _ in range(max(1, args.repeat)):
        t, n_nle, c = timed(lambda: nle_decode(versions))
        t_nle, cpu["nle"] = min(t_nle, t), min(cpu["nle"], c)
        t, n_dec, _ = timed(lambda: ours_decode(files))
        t_dec = min(t_dec, t)
        for workers, threads in ((1, True), (2, True), ("1-one-thread", False)):
            d = out / f"ds-{workers}"
            shutil.rmtree(d, ignore_errors=True)
            run = functools.partial(ingest_ttyrec, [corpus] + PUBLIC, d, progress=False, threads=threads,
                                    workers=1 if workers == "1-one-thread" else workers)
            _, r, c = timed(run)
            if workers in cpu:  # this process's CPU time, all its threads (a 2-worker run's is elsewhere)
                cpu[workers] = min(cpu[workers], c)
            s = r["summary"]
            assert s["failed"] == 0, [e for e in r["sources"] if e["status"] == "failed"]
            if workers not in runs or s["seconds"] < runs[workers]["seconds"]:
                runs[workers] = s
        if args.baseline:  # both checkouts the same way: a fresh process each, one warm-up ingest
            for key, code in (("baseline", args.baseline), ("here", str(ROOT))):
                wall, c = baseline_seconds(code, [corpus] + PUBLIC, out / f"ds-{key}")
                sub[key] = min(sub[key], wall)
                cpu[key] = min(cpu[key], c)
    res = {
        "files": len(files), "frames_nle": n_nle, "frames_ours": n_dec,
        "nle_decode_fps": n_nle / t_nle, "ours_decode_fps": n_dec / t_dec,
        "ingest_1_worker_fps": runs[1]["frames"] / runs[1]["seconds"],
        "ingest_2_workers_fps": runs[2]["frames"] / runs[2]["seconds"],
        "ingest_1_worker_one_thread_fps": runs["1-one-thread"]["frames"] / runs["1-one-thread"]["seconds"],
    }
    res["nle_decode_seconds"] = t_nle
    res["ours_decode_seconds"] = t_dec
    res["ingest_1_worker_seconds"] = runs[1]["seconds"]
    res["ingest_2_workers_seconds"] = runs[2]["seconds"]
    res["time_ratio_ingest_1_vs_nle_decode"] = t_nle / runs[1]["seconds"]
    res["time_ratio_ingest_2_vs_nle_decode"] = t_nle / runs[2]["seconds"]
    res["ratio_ingest_1_vs_nle_decode"] = res["ingest_1_worker_fps"] / res["nle_decode_fps"]
    res["ratio_ingest_2_vs_nle_decode"] = res["ingest_2_workers_fps"] / res["nle_decode_fps"]
    res["ratio_ingest_1_one_thread_vs_nle_decode"] = (res["ingest_1_worker_one_thread_fps"]
                                                      / res["nle_decode_fps"])
    res["ratio_decode_vs_nle_decode"] = res["ours_decode_fps"] / res["nle_decode_fps"]
    res["nle_decode_cpu_seconds"] = cpu["nle"]
    res["ingest_1_worker_cpu_seconds"] = cpu[1]
    res["ingest_1_worker_one_thread_cpu_seconds"] = cpu["1-one-thread"]
    res["cpu_ratio_ingest_1_vs_nle_decode"] = cpu["nle"] / cpu[1]
    res["ingest_1_worker_one_thread_seconds"] = runs["1-one-thread"]["seconds"]
    res["time_ratio_ingest_1_one_thread_vs_nle_decode"] = t_nle / runs["1-one-thread"]["seconds"]
    if args.baseline:
        t_base, t_here = sub["baseline"], sub["here"]
        res["ingest_1_worker_baseline_seconds"] = t_base
        res["ingest_1_worker_subprocess_seconds"] = t_here
        res["ingest_1_worker_baseline_cpu_seconds"] = cpu["baseline"]
        res["ingest_1_worker_subprocess_cpu_seconds"] = cpu["here"]
        res["time_ratio_ingest_1_baseline_vs_nle_decode"] = t_nle / t_base
        res["speedup_ingest_1_vs_baseline"] = t_base / t_here
        res["cpu_speedup_ingest_1_vs_baseline"] = cpu["baseline"] / cpu["here"]
    print(f"frames: NLE {n_nle} (it drops each file's last record), ours {n_dec}")
    for k in ("nle_decode_fps", "ours_decode_fps", "ingest_1_worker_fps", "ingest_2_workers_fps",
              "ingest_1_worker_one_thread_fps"):
        print(f"{k:<32}{res[k]:>12,.0f} frames/s")
    print(f"ratios vs NLE decode-only: ingest 1 worker {res['ratio_ingest_1_vs_nle_decode']:.2f} "
          f"(one thread: {res['ratio_ingest_1_one_thread_vs_nle_decode']:.2f}), "
          f"2 workers {res['ratio_ingest_2_vs_nle_decode']:.2f}, "
          f"our decoder alone {res['ratio_decode_vs_nle_decode']:.2f}")
    print(f"time ratios (same files): ingest 1 worker {res['time_ratio_ingest_1_vs_nle_decode']:.2f} "
          f"(one thread: {res['time_ratio_ingest_1_one_thread_vs_nle_decode']:.2f}), "
          f"2 workers {res['time_ratio_ingest_2_vs_nle_decode']:.2f}")
    print(f"CPU time (all threads of this process; less sensitive to other load): NLE decode "
          f"{cpu['nle']:.3f} s, ingest 1 worker {cpu[1]:.3f} s (one thread: {cpu['1-one-thread']:.3f} s), "
          f"ratio {res['cpu_ratio_ingest_1_vs_nle_decode']:.2f}")
    if args.baseline:
        print(f"baseline ({args.baseline}): ingest 1 worker {t_base:.3f} s (time ratio "
              f"{res['time_ratio_ingest_1_baseline_vs_nle_decode']:.2f}), this checkout timed the same way "
              f"{t_here:.3f} s: {res['speedup_ingest_1_vs_baseline']:.2f}x as fast; CPU time "
              f"{cpu['baseline']:.3f} s against {cpu['here']:.3f} s "
              f"({res['cpu_speedup_ingest_1_vs_baseline']:.2f}x)")
    print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in res.items()}))


if __name__ == "__main__":
    main()
