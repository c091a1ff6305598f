"""Write and read throughput of tty-shaped frames: our store vs a raw numpy copy vs `datasets`.

    python benchmarks/format_io.py [--frames 50000] [--codec blosc|zstd] [--out bench-out/format_io]

Frames are real NetHack screens (NLE, walking policy), tiled to the requested count; the dense
arrays are written with ``--codec``. Figures are frames per second on this machine (one process;
reads are the best of 3 passes, writes one pass); the last line is one JSON object.
  write       TrajectoryWriter end to end: validation, statistics, Parquet + Zarr, checksums, commits
  read_seq    Dataset.steps over the whole dataset in blocks of 4096 (all fields), a new reader per
              pass so every chunk is decompressed (the OS file cache is warm)
  read_win    random [32]-step windows (all fields), warm: the decoded-chunk cache holds the data
  read_win_cold  the same windows with no chunk cache: every window decodes its chunks from disk
  raw_copy    numpy copy of the same in-memory arrays in the same blocks (the ceiling)
  hf_seq/win  the exported Parquet read with datasets in numpy format, same blocks and windows
"""
from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np

BLOCK, WINDOW, N_WINDOWS = 4096, 32, 1000


def record_frames(n_target: int, seed: int = 0):
    """NetHack screens played with NLE (walking policy), as episodes with the env's dataset fields."""
    import ldd_envs
    from ldd_data import Episode
    from ldd_envs.rollouts import play
    env = ldd_envs.make("nethack")
    policy = ldd_envs.make_policy("walk", env, seed=None)
    eps, n, i = [], 0, 0
    while n < min(n_target, 10_000):
        ep = play(env, policy, seed, i, max_steps=500)
        cols = {k: [s[k] for s in ep["steps"]] for k in ep["steps"][0]}
        cols = {k: np.stack(v) if isinstance(v[0], np.ndarray) else v for k, v in cols.items()}
        eps.append(Episode(steps=cols, source="rollout:nethack:walk"))
        n += len(cols["message"])
        i += 1
    return eps, env.fields


def tile(eps, n_target):
    out, n, i = [], 0, 0
    while n < n_target:
        e = eps[i % len(eps)]
        out.append(e)
        n += len(e.steps["message"])
        i += 1
    return out


def timed(fn, repeat: int = 1):
    """Best of ``repeat`` runs (reads repeat 3 times: the first pays for opening files)."""
    best, r = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        r = fn()
        best = min(best, time.perf_counter() - t)
    return best, r


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=50_000)
    ap.add_argument("--codec", default="blosc", help="chunk codec of the dense arrays (blosc, zstd)")
    ap.add_argument("--out", default="bench-out/format_io")
    args = ap.parse_args()
    import datasets
    import ldd_data
    from ldd_data.hub import export_hf

    out = Path(args.out)
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    print("recording NetHack screens ...", flush=True)
    played, fields = record_frames(args.frames)
    eps = tile(played, args.frames)
    n = sum(len(e.steps["message"]) for e in eps)
    dense = ("tty_chars", "tty_colors", "tty_cursor")
    arrays = {k: np.concatenate([e.steps[k] for e in eps]) for k in dense}
    print(f"{n} frames in {len(eps)} episodes", flush=True)

    def write():
        with ldd_data.TrajectoryWriter(out / "ds", fields=fields, codec=args.codec) as w:
            for e in eps:
                w.add_episode(e)
    t_write, _ = timed(write)
    ds = ldd_data.open(out / "ds")
    assert ds.num_steps == n

    def read_seq():  # a fresh reader per pass: chunks are decoded, not served from its cache
        fresh = ldd_data.open(out / "ds")
        for a in range(0, n, BLOCK):
            fresh.steps(a, min(n, a + BLOCK))
    t_seq, _ = timed(read_seq, 3)
    rng = np.random.default_rng(0)
    starts = rng.integers(0, n - WINDOW, N_WINDOWS)

    def read_win():
        for s in starts:
            ds.steps(int(s), int(s) + WINDOW)
    t_win, _ = timed(read_win, 3)
    cold = ldd_data.LocalDataset(out / "ds", chunk_cache_bytes=0)
    t_win_cold, _ = timed(lambda: [cold.steps(int(s), int(s) + WINDOW) for s in starts], 3)
    # the same reads of the dense arrays alone (what a dynamics model consumes)
    def read_seq_dense():
        fresh = ldd_data.open(out / "ds")
        for a in range(0, n, BLOCK):
            fresh.steps(a, min(n, a + BLOCK), fields=dense)
    t_seq_dense, _ = timed(read_seq_dense, 3)

    def raw():
        for a in range(0, n, BLOCK):
            for k in dense:
                arrays[k][a:a + BLOCK].copy()
    t_raw, _ = timed(raw, 3)
    t_raw_win, _ = timed(lambda: [[arrays[k][s:s + WINDOW].copy() for k in dense] for s in starts], 3)

    t_export, _ = timed(lambda: export_hf(ds, out / "hf"))
    hf = datasets.load_dataset(str(out / "hf"), split="train", cache_dir=str(out / "hf-cache"))
    hf = hf.with_format("numpy", columns=list(dense) + ["message", "status"])
    t_hf_seq, _ = timed(lambda: [hf[a:a + BLOCK] for a in range(0, n, BLOCK)], 3)
    t_hf_win, _ = timed(lambda: [hf[int(s):int(s) + WINDOW] for s in starts], 3)

    def mb(p):
        return sum(f.stat().st_size for f in Path(p).rglob("*") if f.is_file()) / 1e6
    win_frames = N_WINDOWS * WINDOW
    r = {
        "frames": n, "episodes": len(eps), "codec": args.codec,
        "write_fps": n / t_write,
        "read_seq_fps": n / t_seq, "read_seq_dense_fps": n / t_seq_dense, "read_win_fps": win_frames / t_win,
        "read_win_cold_fps": win_frames / t_win_cold,
        "raw_copy_seq_fps": n / t_raw, "raw_copy_win_fps": win_frames / t_raw_win,
        "hf_seq_fps": n / t_hf_seq, "hf_win_fps": win_frames / t_hf_win,
        "export_fps": n / t_export,
        "ours_mb": mb(out / "ds"), "hf_parquet_mb": mb(out / "hf"),
        "raw_mb": sum(a.nbytes for a in arrays.values()) / 1e6,
    }
    r["ratio_read_seq_vs_raw"] = r["read_seq_fps"] / r["raw_copy_seq_fps"]
    r["ratio_read_seq_vs_hf"] = r["read_seq_fps"] / r["hf_seq_fps"]
    r["ratio_read_win_vs_hf"] = r["read_win_fps"] / r["hf_win_fps"]
    r["ratio_read_win_vs_raw"] = r["read_win_fps"] / r["raw_copy_win_fps"]
    r["ratio_read_win_cold_vs_hf"] = r["read_win_cold_fps"] / r["hf_win_fps"]
    r["ratio_write_vs_raw"] = r["write_fps"] / r["raw_copy_seq_fps"]
    print(f"{'':<26}{'frames/s':>14}")
    for k in ("write_fps", "read_seq_fps", "read_seq_dense_fps", "read_win_fps", "read_win_cold_fps",
              "raw_copy_seq_fps", "raw_copy_win_fps", "hf_seq_fps", "hf_win_fps", "export_fps"):
        print(f"{k:<26}{r[k]:>14,.0f}")
    print(f"on disk: ours {r['ours_mb']:.1f} MB, exported Parquet {r['hf_parquet_mb']:.1f} MB, "
          f"raw arrays {r['raw_mb']:.1f} MB")
    print(f"ratios: read seq vs raw copy {r['ratio_read_seq_vs_raw']:.3f}, "
          f"vs datasets {r['ratio_read_seq_vs_hf']:.2f}; "
          f"windows vs datasets {r['ratio_read_win_vs_hf']:.2f} (cold {r['ratio_read_win_cold_vs_hf']:.2f}), "
          f"vs raw {r['ratio_read_win_vs_raw']:.3f}; "
          f"write vs raw copy {r['ratio_write_vs_raw']:.3f}")
    print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()}))


if __name__ == "__main__":
    main()
