"""Frames/s of our ``[B, T]`` lane stream against ``nle.dataset.TtyrecDataset``, same games, same run.

    python benchmarks/loader.py [--games 16] [--max-steps 1000] [--batch 8] [--seq 32] [--repeat 5]
                                [--decode-threads N] [--out bench-out/loader]

Games are recorded here with NLE (walking policy), then (a) put in a TtyrecDataset sqlite db in a
temp dir and (b) ingested with ``ldd-data ingest ttyrec``. Each side reads one full pass over all
games as B lanes of T frames (tty_chars, tty_colors, tty_cursor, done), NLE with its threadpool of
B threads (its documented use; it decodes the ttyrecs in C++ on those threads), ours in-process with
its one prefetch thread plus N decode threads (``WindowStream(decode_threads=N)``, zstd chunks decoded
one batch ahead; the stream's default N unless ``--decode-threads``), and again with N = 0 (the
prefetch thread decodes; ``ours_serial``), so the effect of the decode threads shows in the same run
(and, in a further figure, also tokenising message and status, N decode threads). Both sides
start each pass cold in the same way: a fresh dataset object (ours: new reader, chunk caches and
token tables; the OS page cache is warm for both). The passes are interleaved (NLE, ours, ours+text)
``--repeat`` times and each figure is the best pass, so load from other processes on the machine
skews neither side more. Each engine counts frames its own way (ours: one per terminal-output
record, which are more); both the frames/s ratio and the wall-time ratio for the same games are
printed, and the target is frames/s ratio >= 4.

Then the data-wait fraction during pretraining: ``ldd-train pretrain`` (the NetHack model at its
defaults, the same B and T, every text field it reads) runs ``--train-steps`` steps on the same
dataset and its ``data_wait_frac`` (time blocked on the stream / step time, after a warm-up row) is
reported; target < 5%. The last line is one JSON object.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def nle_layout(games: Path, tmp: Path) -> Path:
    """The same recordings laid out as ``add_nledata_directory`` reads them: it takes the text after
    ``ttyrecname=`` to the end of the xlogfile line as the file name, so that field goes last (our
    recorder writes it last too; this also serves recordings made before it did)."""
    root = tmp / "nle_data"
    (root / "games").mkdir(parents=True)
    for f in games.glob("*.ttyrec*.bz2"):
        (root / "games" / f.name).symlink_to(f.resolve())
    for x in games.glob("*.xlogfile"):
        lines = []
        for line in x.read_text().splitlines():
            parts = line.split("\t")
            parts = [p for p in parts if not p.startswith("ttyrecname=")] + \
                    [p for p in parts if p.startswith("ttyrecname=")]
            lines.append("\t".join(parts))
        (root / "games" / x.name).write_text("\n".join(lines) + "\n")
    return root


def nle_db(rec_parent: Path, tmp: Path) -> str:
    import nle.dataset as nld
    db = str(tmp / "ttyrecs.db")
    nld.db.create(db)
    nld.populate_db.add_nledata_directory(str(nle_layout(rec_parent / "games", tmp)), "bench", db)
    return db


def nle_pass(db: str, B: int, T: int) -> tuple[int, float]:
    import nle.dataset as nld
    with ThreadPoolExecutor(max_workers=B) as pool:
        ds = nld.TtyrecDataset("bench", batch_size=B, seq_length=T, dbfilename=db, threadpool=pool,
                               shuffle=True, loop_forever=False)
        frames, t0 = 0, time.perf_counter()
        for mb in ds:
            frames += int((mb["gameids"] != 0).sum())
        return frames, time.perf_counter() - t0


def ours_pass(dataset: Path, B: int, T: int, text: bool, decode_threads: int | None = None) -> tuple[int, float]:
    from ldd_train.data import WindowStream
    fields = ["tty_chars", "tty_colors", "tty_cursor"] + (["message", "status"] if text else [])
    s = WindowStream(dataset, B, T, mode="lanes", fields=fields, epochs=1, seed=0, decode_threads=decode_threads)
    frames, t0 = 0, time.perf_counter()
    for b in s:
        frames += int(b["mask"].sum())
    return frames, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--games", type=int, default=16)
    ap.add_argument("--max-steps", type=int, default=1000)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--seq", type=int, default=32)
    ap.add_argument("--repeat", type=int, default=5, help="interleaved passes per figure; the best counts")
    ap.add_argument("--train-steps", type=int, default=30, help="pretraining steps for the data-wait figure")
    ap.add_argument("--decode-threads", type=int, default=None,
                    help="our decode threads (default: WindowStream's); ours_serial always uses 0")
    ap.add_argument("--out", default="bench-out/loader")
    a = ap.parse_args()
    from ldd_train.data import stream as _stream
    N = _stream.DECODE_THREADS if a.decode_threads is None else a.decode_threads
    from ldd_data.sources.nethack.record import record
    from ldd_data.sources.nethack.recordings import ingest_ttyrec

    out = Path(a.out)
    rec_parent, data = out / "recordings", out / "dataset"
    if not (rec_parent / "games" / "done").exists():
        shutil.rmtree(out, ignore_errors=True)
        record(rec_parent / "games", a.games, "walk", 0, a.max_steps, progress=False)
        (rec_parent / "games" / "done").touch()
    if not (data / "manifest.json").exists():
        ingest_ttyrec([rec_parent / "games"], data, progress=False)
    with tempfile.TemporaryDirectory() as tmp:
        db = nle_db(rec_parent, Path(tmp))
        nle_pass(db, a.batch, a.seq)  # warm the page cache, the vocab cache and compiled kernels
        ours_pass(data, a.batch, a.seq, False, N)
        ours_pass(data, a.batch, a.seq, False, 0)
        ours_pass(data, a.batch, a.seq, True, N)
        runs: dict[str, list] = {"nle": [], "ours": [], "serial": [], "text": []}
        for _ in range(max(1, a.repeat)):
            runs["nle"].append(nle_pass(db, a.batch, a.seq))
            runs["ours"].append(ours_pass(data, a.batch, a.seq, False, N))
            runs["serial"].append(ours_pass(data, a.batch, a.seq, False, 0))
            runs["text"].append(ours_pass(data, a.batch, a.seq, True, N))
        (nf, nt), (of, ot), (sf, st), (tf, tt) = (min(runs[k], key=lambda r: r[1])
                                                  for k in ("nle", "ours", "serial", "text"))
    res = {"games": a.games, "B": a.batch, "T": a.seq, "repeat": a.repeat,
           "nle_threads": a.batch, "ours_threads": f"1 prefetch + {N} decode",
           "nle_frames": nf, "nle_s": round(nt, 3), "nle_fps": round(nf / nt),
           "ours_frames": of, "ours_s": round(ot, 3), "ours_fps": round(of / ot),
           "ours_serial_s": round(st, 3), "ours_serial_fps": round(sf / st),
           "ours_text_s": round(tt, 3), "ours_text_fps": round(tf / tt),
           "fps_ratio": round(of / ot / (nf / nt), 2), "fps_ratio_serial": round(sf / st / (nf / nt), 2),
           "time_ratio": round(nt / ot, 2), "fps_ratio_with_text": round(tf / tt / (nf / nt), 2)}
    print(f"TtyrecDataset ({a.batch} threads)           {nf:8d} frames {nt:7.3f} s {res['nle_fps']:9d} frames/s")
    print(f"ours (lanes; 1 prefetch + {N} decode)  {of:8d} frames {ot:7.3f} s {res['ours_fps']:9d} frames/s")
    print(f"ours (lanes; 1 prefetch + 0 decode)  {sf:8d} frames {st:7.3f} s {res['ours_serial_fps']:9d} frames/s")
    print(f"ours (lanes+text; 1 + {N} decode)      {tf:8d} frames {tt:7.3f} s {res['ours_text_fps']:9d} frames/s")
    print(f"ratio frames/s {res['fps_ratio']}x (with text {res['fps_ratio_with_text']}x), "
          f"wall time for the same games {res['time_ratio']}x; target frames/s >= 4x")
    res.update(data_wait(data, a.batch, a.seq, a.train_steps, out / "pretrain"))
    print(f"pretraining (NetHack model, B={a.batch}, T={a.seq}): {res['train_frames_per_s']} frames/s, "
          f"waiting for data {100 * res['data_wait_frac']:.2f}% of step time; target < 5%")
    print(json.dumps(res))


def data_wait(data: Path, B: int, T: int, steps: int, run: Path) -> dict:
    from ldd_train.config import PretrainConfig
    from ldd_train.loops.pretrain import pretrain
    from ldd_train.runs import read_metrics
    shutil.rmtree(run, ignore_errors=True)
    every = max(1, steps // 3)
    pretrain(PretrainConfig(dataset=str(data), out=str(run), steps=steps, batch_size=B, seq_len=T - 1,
                            loss_steps=8, log_every=every, eval_every=0, eval_batches=1, checkpoint_every=0,
                            holdout=0.0, progress=False))
    rows = [r for r in read_metrics(run) if r["split"] == "train"][1:]   # the first row holds the warm-up
    wait = sum(r["data_wait_frac"] for r in rows) / len(rows)   # rows cover equal numbers of steps
    return {"train_steps": steps, "train_frames_per_s": round(sum(r["frames_per_s"] for r in rows) / len(rows), 1),
            "data_wait_frac": round(wait, 4)}


if __name__ == "__main__":
    main()
