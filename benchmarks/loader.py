"""Frames/s of our ``[B, T]`` lane stream against ``nle.dataset.TtyrecDataset``, same games, same run.

    python benchmarks/loader.py [--games 16] [--max-steps 1000] [--batch 8] [--seq 32] [--repeat 5]
                                [--decode-threads N] [--codec blosc|zstd] [--out bench-out/loader]

Games are recorded here with NLE (walking policy), then (a) put in a TtyrecDataset sqlite db in a
temp dir and (b) ingested with ``ldd-data ingest ttyrec`` (its default codec unless ``--codec``;
a dataset already in ``--out`` is reused, so give each codec its own). Each side reads one full pass over all
games as B lanes of T frames (tty_chars, tty_colors, tty_cursor, done), NLE with its threadpool of
B threads (its documented use; it decodes the ttyrecs in C++ on those threads), ours in-process in
three configurations: the stream's defaults (one prefetch thread makes the batches; ``ours``), no
prefetch thread (batches made in the consumer's thread; ``ours_inline``), and the prefetch thread plus
``--decode-threads`` (default 1) threads decoding chunks one batch ahead (``ours_decode_ahead``); and
the defaults again also tokenising message and status (``ours_text``). The headline ratio is the
defaults'. Both sides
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


def ours_pass(dataset: Path, B: int, T: int, text: bool, **stream_kw) -> tuple[int, float]:
    from ldd_train.data import WindowStream
    fields = ["tty_chars", "tty_colors", "tty_cursor"] + (["message", "status"] if text else [])
    s = WindowStream(dataset, B, T, mode="lanes", fields=fields, epochs=1, seed=0, **stream_kw)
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
    ap.add_argument("--decode-threads", type=int, default=1,
                    help="decode threads of the ours_decode_ahead figure")
    ap.add_argument("--codec", default=None, help="chunk codec of the ingested dataset (default: ingest's)")
    ap.add_argument("--out", default="bench-out/loader")
    a = ap.parse_args()
    N = a.decode_threads
    from ldd_data.sources.nethack.record import record
    from ldd_data.sources.nethack.recordings import ingest_ttyrec

    out = Path(a.out)
    rec_parent, data = out / "recordings", out / "dataset"
    if not (rec_parent / "games" / "done").exists():
        shutil.rmtree(out, ignore_errors=True)
        record(rec_parent / "games", a.games, "walk", 0, a.max_steps, progress=False)
        (rec_parent / "games" / "done").touch()
    if not (data / "manifest.json").exists():
        ingest_ttyrec([rec_parent / "games"], data, progress=False, **({"codec": a.codec} if a.codec else {}))
    with tempfile.TemporaryDirectory() as tmp:
        db = nle_db(rec_parent, Path(tmp))
        nle_pass(db, a.batch, a.seq)  # warm the page cache, the vocab cache and compiled kernels
        configs = {"ours": dict(text=False), "inline": dict(text=False, prefetch=0, decode_threads=0),
                   "ahead": dict(text=False, decode_threads=N), "text": dict(text=True)}
        for kw in configs.values():
            ours_pass(data, a.batch, a.seq, **kw)
        runs: dict[str, list] = {k: [] for k in ["nle", *configs]}
        for _ in range(max(1, a.repeat)):
            runs["nle"].append(nle_pass(db, a.batch, a.seq))
            for k, kw in configs.items():
                runs[k].append(ours_pass(data, a.batch, a.seq, **kw))
        best = {k: min(v, key=lambda r: r[1]) for k, v in runs.items()}
    nf, nt = best["nle"]
    fps = {k: f / t for k, (f, t) in best.items()}
    import ldd_data
    ds = ldd_data.open(data)
    codecs = sorted({ds.array(k, "tty_chars").codec for k in range(len(ds.shards))})
    res = {"codec": "+".join(codecs), "games": a.games, "B": a.batch, "T": a.seq, "repeat": a.repeat,
           "nle_threads": a.batch,
           "ours_threads": f"1 prefetch (inline: 0; decode_ahead: 1 prefetch + {N} decode)",
           "nle_frames": nf, "nle_s": round(nt, 3), "nle_fps": round(fps["nle"]),
           "ours_frames": best["ours"][0],
           "ours_s": round(best["ours"][1], 3), "ours_fps": round(fps["ours"]),
           "ours_inline_fps": round(fps["inline"]), "ours_decode_ahead_fps": round(fps["ahead"]),
           "ours_text_fps": round(fps["text"]),
           "fps_ratio": round(fps["ours"] / fps["nle"], 2),
           "fps_ratio_inline": round(fps["inline"] / fps["nle"], 2),
           "fps_ratio_decode_ahead": round(fps["ahead"] / fps["nle"], 2),
           "fps_ratio_with_text": round(fps["text"] / fps["nle"], 2),
           "time_ratio": round(nt / best["ours"][1], 2)}
    rows = [(f"TtyrecDataset ({a.batch} threads)", "nle"), ("ours (defaults: 1 prefetch thread)", "ours"),
            ("ours (no prefetch thread)", "inline"), (f"ours (1 prefetch + {N} decode)", "ahead"),
            ("ours (defaults, + message/status text)", "text")]
    for label, k in rows:
        f, t = best[k]
        print(f"{label:<40}{f:8d} frames {t:7.3f} s {round(fps[k]):9d} frames/s")
    print(f"dense arrays: {res['codec']}")
    print(f"ratio frames/s {res['fps_ratio']}x (no prefetch thread {res['fps_ratio_inline']}x, decode ahead "
          f"{res['fps_ratio_decode_ahead']}x, with text {res['fps_ratio_with_text']}x), "
          f"wall time for the same games "
          f"{res['time_ratio']}x; target frames/s >= 4x")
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
    return {"train_steps": steps,
            "train_frames_per_s": round(sum(r["frames_per_s"] for r in rows) / len(rows), 1),
            "data_wait_frac": round(wait, 4)}


if __name__ == "__main__":
    main()
