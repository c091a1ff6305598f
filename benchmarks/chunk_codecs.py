"""Decode speed and size of the dense arrays' chunk codecs on real NetHack screens: our decoders
against the reference ones, and each codec against the others.

    python benchmarks/chunk_codecs.py [--frames 8000] [--rounds 7]

Screens are played with NLE (walking policy) and written with our writer (``zarr_write``), one
array per codec: blosc (LZ4 inside, the default), zstd at levels 1 and 3, and format 1.1's
numcodecs.lz4. The stored chunks (~128 KiB of frames each, crc-checked, read once) are then
decoded again and again into one reused buffer by
  ours         ``FastShardArray._decode``: what a read does (Blosc frame parsed in Python, liblz4 /
               libzstd through ctypes)
  ours_kernel  the rows of every chunk in one call of the Numba kernel a decode thread runs
  numcodecs    the reference decoder (numcodecs' Blosc, Zstd, LZ4)
  blosc2       python-blosc2's decompress (blosc frames; only when blosc2 is installed)
Every decoder's output is compared with the frames first. Rounds interleave all codecs and
decoders; each figure is the best round (GB/s of decoded bytes). The last line is one JSON object.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

CODECS = {"blosc": ("blosc", 3), "zstd1": ("zstd", 1), "zstd3": ("zstd", 3), "lz4_legacy": ("lz4", 3)}


def decoders(a, raws: list[bytes], buf: np.ndarray) -> dict:
    """name -> a function decoding every chunk once into ``buf`` (the last one is left there)."""
    from numcodecs import LZ4, Blosc, Zstd

    from ldd_data.format import decode_threads
    out = {"ours": lambda: [a._decode(i, buf, r) for i, r in enumerate(raws)]}
    many = decode_threads._decode_many(a.kind)
    plans = [a._rows(i, buf, r) for i, r in enumerate(raws)]
    if many is not None and all(p is not None and p[1] is None for p in plans):
        rows = np.array([row for p in plans for row in p[0]], np.uint64)
        res = np.zeros(len(rows), np.uint64)
        out["ours_kernel"] = lambda: many(rows, res)
    ref = {"blosc": Blosc, "zstd": Zstd, "lz4": LZ4}[a.codec]()
    bodies = [memoryview(r)[:-4] for r in raws]
    out["numcodecs"] = lambda: [ref.decode(b, out=buf) for b in bodies]
    if a.codec == "blosc":
        try:
            import blosc2
            out["blosc2"] = lambda: [blosc2.decompress(b, dst=buf) for b in bodies]
        except ImportError:
            pass
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=8000)
    ap.add_argument("--rounds", type=int, default=7)
    args = ap.parse_args()
    from format_io import record_frames

    from ldd_data.format import zarr_read, zarr_write
    from ldd_data.format.shard_write import chunk_frames
    played, fields = record_frames(args.frames)
    spec = {f.name: f for f in fields}
    names = ("tty_chars", "tty_colors")
    frames = {k: np.concatenate([e.steps[k] for e in played])[:args.frames] for k in names}
    cases, result = {}, {"frames": len(frames["tty_chars"]), "arrays": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            data = frames[name]
            for label, (codec, level) in CODECS.items():
                path = Path(tmp) / f"{name}-{label}"
                zarr_write.write_array(path, data, chunk_frames(spec[name]), level, codec=codec)
                a = zarr_read.open_fast(path)
                a._open()
                n_full = data.shape[0] // a.chunk  # whole chunks only: every decode is the same size
                raws = [a._raw(i) for i in range(n_full)]
                buf = np.empty(a.chunk_shape, a.dtype)
                fns = decoders(a, raws, buf)
                for dec, fn in fns.items():  # check each decoder's output (its last chunk) before timing it
                    buf.fill(0)
                    fn()
                    np.testing.assert_array_equal(buf, data[(n_full - 1) * a.chunk:n_full * a.chunk],
                                                  err_msg=f"{name} {label} {dec}")
                stored = sum(len(r) for r in raws)
                raw_bytes = n_full * a._nbytes
                result["arrays"][f"{name}/{label}"] = {"stored_kb": round(stored / 1e3, 1),
                                                       "ratio": round(raw_bytes / stored, 1)}
                for dec, fn in fns.items():
                    cases[(name, label, dec)] = (fn, raw_bytes)
        best = {k: float("inf") for k in cases}
        for _ in range(args.rounds):  # interleaved: every case once per round
            for k, (fn, _) in cases.items():
                t = time.perf_counter()
                fn()
                best[k] = min(best[k], time.perf_counter() - t)
    print(f"{result['frames']} NetHack frames; decode GB/s (best of {args.rounds} interleaved rounds)")
    cols = ("ours", "ours_kernel", "numcodecs", "blosc2")
    print(f"{'array/codec':<24}{'kB':>8}{'ratio':>7}" + "".join(f"{d:>13}" for d in cols))
    for key, info in result["arrays"].items():
        name, label = key.split("/")
        gbs = {d: cases[(name, label, d)][1] / best[(name, label, d)] / 1e9
               for (n, lb, d) in cases if (n, lb) == (name, label)}
        info["decode_gb_s"] = {d: round(v, 2) for d, v in gbs.items()}
        info["ours_vs_numcodecs"] = round(gbs["ours"] / gbs["numcodecs"], 2)
        if "blosc2" in gbs:
            info["ours_vs_blosc2"] = round(gbs["ours"] / gbs["blosc2"], 2)
        print(f"{key:<24}{info['stored_kb']:>8}{info['ratio']:>7}"
              + "".join(f"{gbs[d]:>13.2f}" if d in gbs else f"{'-':>13}" for d in cols))
    for name in names:
        b, z = result["arrays"][f"{name}/blosc"], result["arrays"][f"{name}/zstd3"]
        vs2 = f", vs blosc2 {b['ours_vs_blosc2']}x" if "ours_vs_blosc2" in b else ""
        print(f"{name}: ours blosc decodes {b['decode_gb_s']['ours'] / z['decode_gb_s']['ours']:.2f}x "
              f"as fast as ours zstd(3), stores {z['ratio'] / b['ratio']:.2f}x more; ours blosc vs "
              f"numcodecs {b['ours_vs_numcodecs']}x{vs2}")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
