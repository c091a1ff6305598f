"""Terminal engines for NetHack ttyrecs: speed on one core and correctness, on the same files.

    python benchmarks/ttyrec_engines.py [--games 3] [--steps 3000] [--skip-slow]

Files: the public-server recordings that ship in nle's wheel (nle/tests) plus NLE-recorded games
(NetHackChallenge-v0, random actions, recorded with save_ttyrec_every=1 into a temporary folder).

Engines (every one is given the records by the same reader and, except NLE, the same inferred
terminal size):
  ldd-numba     ldd_data.sources.ttyrec.decode, compiled engine (chars, colours, cursor)
  ldd-python    the same decoder with the pure-Python reference engine
  nle           nle's C Converter (24x80, its own bz2 reader; chars, colours, cursor)
  pyavt         pyavt 0.1.2 (asciinema's avt), changed rows re-read as text (chars, cursor)
  pyavt+colour  pyavt with colours read cell by cell from its pen objects
  pyte          pyte 0.8.2, full screen snapshot per frame (chars, cursor)

Speed: frames/s = frames the engine produced / wall seconds, one process, after a warm-up pass.
On v2/v3 files NLE makes one frame per keypress and the others one per output record, so the
table also gives "nle-eq": NLE's frame count on the same files / the engine's seconds.

Correctness: (a) nle's expected-screen suite (frame.N, finalframe, colours, rowscols, timestamps,
v2/v3 frames and actions; for NLE with the sizes nle's own tests use), (b) the cases where NLE's
converter is known wrong, as constructed byte streams with hand-written expected screens.
The last line printed is one JSON object with every number.
"""
from __future__ import annotations

import argparse
import bz2
import codecs
import json
import os
import struct
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ldd_data.sources.ttyrec import charmaps, decode, scan_geometry  # noqa: E402
from ldd_data.sources.ttyrec.container import CH_KEY, CH_OUTPUT, _iter_tuples, detect  # noqa: E402
from ldd_data.sources.ttyrec.reference import nle_converter_batches  # noqa: E402

ROWS, COLS = 24, 80


# ---- inputs --------------------------------------------------------------------------------------

def nle_tests_dir() -> Path | None:
    try:
        import nle
    except ImportError:
        return None
    d = Path(nle.__file__).parent / "tests"
    return d if (d / "2020-10-03.17_27_10.ttyrec.bz2").exists() else None


def record_games(outdir: Path, games: int, steps: int, seed: int = 0) -> list[Path]:
    import gymnasium as gym
    import nle  # noqa: F401  (registers the environments)
    env = gym.make("NetHackChallenge-v0", save_ttyrec_every=1, savedir=str(outdir),
                   max_episode_steps=steps)
    rng = np.random.default_rng(seed)
    for _ in range(games):
        env.reset()
        for _ in range(steps):
            _, _, term, trunc, _ = env.step(int(rng.integers(env.action_space.n)))
            if term or trunc:
                break
    env.close()
    return sorted(outdir.glob("*.ttyrec*.bz2"))


# ---- engines: each returns (frames, chars [n,24,80] or None) --------------------------------------

DEC_FIRST = dict(charmaps.UNICODE_TO_ASCII)
DEC_FIRST[0x2592] = charmaps.DEC_TO_ASCII[ord("a")]  # engines render DEC 'a' as this


class _Fold(dict):
    def __missing__(self, cp):
        return cp if cp < 256 else charmaps.SUBSTITUTE


FOLD_DEC = _Fold(DEC_FIRST)


def _fold_row(text: str) -> bytes:
    b = text[:COLS].translate(FOLD_DEC).encode("latin-1", "replace")
    return b.ljust(COLS, b" ")


def _decoder(geo):
    if geo.encoding == "cp437":
        return lambda data: data.decode("cp437")
    d = codecs.getincrementaldecoder("utf-8")("replace")
    return d.decode


def run_ldd(path, keep, engine, sgr="xterm"):
    out, n = [], 0
    for b in decode(path, engine=engine, sgr=sgr):
        n += len(b)
        if keep:
            out.append(b)
    return n, out


def run_nle(path, keep, rows=ROWS, cols=COLS):
    n, frames = 0, []
    for batch in nle_converter_batches(path, detect(path).version, rows, cols, batch=1024):
        n += len(batch[0])
        if keep:
            frames.append(batch)
    return n, frames


def run_pyavt(path, keep, colours=False):
    import avt
    geo = scan_geometry(path)
    vt = avt.Vt(geo.cols, geo.rows)
    dec = _decoder(geo)
    chars = np.full((ROWS, COLS), 32, np.uint8)
    colors = np.zeros((ROWS, COLS), np.int8)
    out, n = [], 0
    for _sec, _usec, ch, data in _iter_tuples(path):
        if ch != CH_OUTPUT or not data:
            continue
        lines, _ = vt.feed_str(dec(data))
        for r in lines:
            if r < ROWS:
                line = vt[r]
                chars[r] = np.frombuffer(_fold_row(line.text), np.uint8)
                if colours:
                    for c, cell in enumerate(line.cells[:COLS]):
                        p = cell.pen
                        fgc = p.foreground
                        if fgc is None:
                            v = 0 if cell.char in (" ", "") else 7
                        else:
                            i = fgc[0] if isinstance(fgc, avt.Color.Indexed) else 7
                            v = (i | 8) if (p.bold and i < 8) else i
                        colors[r, c] = v + (16 if p.inverse else 0)
        cur = vt.cursor
        n += 1
        if keep:
            out.append((chars.copy(), (min(cur.row, ROWS), min(cur.col, COLS))))
    return n, out


def run_pyte(path, keep):
    import pyte
    geo = scan_geometry(path)
    screen = pyte.Screen(geo.cols, geo.rows)
    stream = pyte.Stream(screen)
    dec = _decoder(geo)
    out, n = [], 0
    for _sec, _usec, ch, data in _iter_tuples(path):
        if ch != CH_OUTPUT or not data:
            continue
        stream.feed(dec(data))
        disp = screen.display
        chars = np.frombuffer(b"".join(_fold_row(disp[r]) for r in range(ROWS)),
                              np.uint8).reshape(ROWS, COLS)
        n += 1
        if keep:
            out.append((chars, (min(screen.cursor.y, ROWS), min(screen.cursor.x, COLS))))
    return n, out


def available():
    engines = {"ldd-numba": None, "ldd-python": None}
    try:
        import numba  # noqa: F401
    except ImportError:
        engines.pop("ldd-numba")
    for name, mod in (("nle", "nle"), ("pyavt", "avt"), ("pyavt+colour", "avt"), ("pyte", "pyte")):
        try:
            __import__(mod)
            engines[name] = None
        except ImportError:
            pass
    return list(engines)


def speed_fn(name):
    return {"ldd-numba": lambda p: run_ldd(p, False, "numba")[0],
            "ldd-python": lambda p: run_ldd(p, False, "python")[0],
            "nle": lambda p: run_nle(p, False)[0],
            "pyavt": lambda p: run_pyavt(p, False)[0],
            "pyavt+colour": lambda p: run_pyavt(p, False, True)[0],
            "pyte": lambda p: run_pyte(p, False)[0]}[name]


# ---- frames as (chars list, cursors list, keys) for the correctness checks ------------------------

def frames_of(name, path, nle_rows=ROWS, nle_cols=COLS):
    """(chars [n,24,80], cursor [n,2] (row, col), per-key frame indices or None, colours or None)."""
    if name.startswith("ldd"):
        bs = run_ldd(path, True, name.split("-")[1])[1]
        if not bs:
            return np.zeros((0, ROWS, COLS), np.uint8), np.zeros((0, 2), int), None, None
        chars = np.concatenate([b.tty_chars for b in bs])
        cur = np.concatenate([b.tty_cursor for b in bs]).astype(int)
        keys = np.concatenate([b.keys for b in bs])
        kf = keys["frame"][keys["frame"] >= 0]
        return chars, cur, kf, np.concatenate([b.tty_colors for b in bs])
    if name == "nle":
        n, fr = run_nle(path, True, nle_rows, nle_cols)
        if not fr:
            return np.zeros((0, ROWS, COLS), np.uint8), np.zeros((0, 2), int), None, None
        ch = np.concatenate([f[0] for f in fr])[:, :ROWS, :COLS]
        cu = np.concatenate([f[2] for f in fr]).astype(int)
        co = np.concatenate([f[1] for f in fr])[:, :ROWS, :COLS]
        return ch, cu, np.arange(len(ch)) if detect(path).version > 1 else None, co
    fn = run_pyte if name == "pyte" else run_pyavt
    n, out = fn(path, True) if name != "pyavt+colour" else run_pyavt(path, True, True)
    if not out:
        return np.zeros((0, ROWS, COLS), np.uint8), np.zeros((0, 2), int), None, None
    chars = np.stack([o[0] for o in out])
    cur = np.array([o[1] for o in out])
    kf = None
    if detect(path).version > 1:  # keys follow the newest frame, as in ldd
        kf, f = [], -1
        for _sec, _usec, ch, data in _iter_tuples(path):
            if ch == CH_OUTPUT and data:
                f += 1
            elif ch == CH_KEY and f >= 0:
                kf.append(f)
        kf = np.array(kf)
    return chars, cur, kf, None


def _rows(chars) -> list[str]:
    return [r.tobytes().decode("latin-1").rstrip() for r in chars]


def suite(name, d: Path) -> dict[str, bool]:
    """nle's expected-screen suite; NLE runs with the sizes its own tests use."""
    res = {}

    def exp(fn):
        return [x.rstrip() for x in (d / fn).read_text().splitlines()]

    for stem, cols in (("2009-02-05.10_33_51", 80), ("2012-02-16.21_09_51", 120),
                       ("2017-07-28.18_44_17", 120), ("2019-11-18.08_52_15", 120)):
        ch, cu, _, _ = frames_of(name, d / f"{stem}.ttyrec.bz2", 25, cols)
        e = exp(f"{stem}.frame.10.txt")
        res[f"{stem}.frame.10"] = len(ch) > 9 and _rows(ch[9])[:len(e)] == e
    stem = "2020-10-03.17_27_10"
    ch, cu, _, co = frames_of(name, d / f"{stem}.ttyrec.bz2", 25, 80)
    colrows = [tuple(int(i) for i in x.split())
               for x in (d / f"{stem}.rowscols.txt").read_text().splitlines()]
    got = [(int(c), int(r)) for r, c in cu[:len(colrows)]]
    res["2020.rowscols(2431)"] = got == colrows
    res["2020.finalframe"] = len(ch) > 2430 and _rows(ch[2430]) == exp(f"{stem}.finalframe.txt")
    if co is not None and name != "ldd-python":
        colour_rows = (d / f"{stem}.finalframe.colors.txt").read_text().splitlines()
        e = np.array([[int(c) for c in x.split(",")] for x in colour_rows])
        if name.startswith("ldd"):
            bs = list(decode(d / f"{stem}.ttyrec.bz2", sgr="nle"))
            co = np.concatenate([b.tty_colors for b in bs])
            res["2020.finalframe.colours(sgr=nle)"] = bool(np.array_equal(co[2430].astype(int), e))
        else:
            res["2020.finalframe.colours"] = bool(np.array_equal(co[2430].astype(int), e))
    with bz2.open(d / f"{stem}.timestamps.txt.bz2") as f:
        stamps = [float(x) for x in f]
    if name.startswith("ldd"):
        ts = np.concatenate([b.timestamp for b in decode(d / f"{stem}.ttyrec.bz2")])
        res["2020.timestamps(2432)"] = len(ts) == 2432 and bool(np.allclose(ts, stamps, atol=1e-6))
    for fn, k, cols in (("nle.2734875.0", 150, 120), ("nle.2783801.0", 44, 120)):
        ext = "ttyrec2.bz2" if "2734875" in fn else "ttyrec3.bz2"
        ch, cu, kf, _ = frames_of(name, d / f"{fn}.{ext}", 25, cols)
        e = exp(f"{fn}.frame.{k}.txt")
        ok = kf is not None and len(kf) >= k and _rows(ch[kf[k - 1]])[:len(e)] == e
        res[f"{fn}.frame.{k}"] = bool(ok)
    return res


# ---- gap cases -----------------------------------------------------------------------------------

def v1(chunks):
    return b"".join(struct.pack("<iii", 1_600_000_000 + i, 0, len(c)) + c for i, c in enumerate(chunks))


def v2(chunks):
    return b"".join(struct.pack("<iiiB", 1_600_000_000 + i, 0, len(c), 0) + c for i, c in enumerate(chunks))


KEY_V2 = struct.pack("<iiiB", 1_600_000_100, 0, 1, 1) + b"j"  # NLE makes v2 frames at keys
DRAW24 = b"".join(b"\x1b[%d;1HL%02d" % (r + 1, r) for r in range(24))
GAPS = [
    # name, stream, frame to check, expected rows {row: text}, expected cursor or None
    ("last record kept", v1([b"\x1b[2J\x1b[HA", b"B", b"C"]), 2, {0: "ABC"}, (0, 3)),
    ("utf-8: one cell per character", v1(["\x1b[H│·─x".encode()]), 0, {0: "|.-x"}, (0, 4)),
    ("utf-8 split across records", v1([b"\x1b[Ha\xe2\x94", b"\x82b"]), 1, {0: "a|b"}, (0, 3)),
    ("escape split across records", v1([b"\x1b[H\x1b[2", b";3HX"]), 1, {1: "  X"}, (1, 3)),
    ("SO + SGR 0 + SI keeps line drawing",
     v1([b"\x1b)0\x1b[H\x0e\x1b[0mlqk\x1b[1mx\x0f\x1b[0mq"]), 0, {0: "---|q"}, None),
    ("DEC graphics (ESC ( 0)", v1([b"\x1b(0\x1b[Hlqkxmj~`a\x1b(B"]), 0, {0: "---|--.}|"}, None),
    ("IBMgraphics (CP437)", v1([b"\x1b[H\xda\xc4\xbf\xb3\xfa\xc0\xd9"]), 0, {0: "---|.--"}, None),
    ("scroll region", v1([DRAW24, b"\x1b[3;6r\x1b[6;1H\n"]), 1,
     {1: "L01", 2: "L03", 3: "L04", 4: "L05", 5: "", 6: "L06", 23: "L23"}, None),
    ("line longer than 80 columns (v1)", v1([b"\x1b[1;100Hx", b"\x1b[2;70Habcdefghijklmnopqrst"]), 1,
     {1: " " * 69 + "abcdefghijk", 2: ""}, (1, 80)),
    ("24-row file scrolls at row 24", v1([b"\x1b[24;1HX\n"]), 0, {22: "X", 23: ""}, (23, 1)),
    ("NLE terminal wraps at 80 (v2)", v2([b"\x1b[2;70Habcdefghijklmnopqrst"]) + KEY_V2, 0,
     {1: " " * 69 + "abcdefghijk", 2: "lmnopqrst"}, (2, 9)),
]


BEL_V1 = struct.pack("<iii", 1_700_000_000, 0, 1) + b"\x07"
BEL_V2 = struct.pack("<iiiB", 1_700_000_000, 0, 1, 0) + b"\x07"


def gap_results(name, tmp: Path) -> dict[str, bool]:
    res = {}
    for i, (case, data, k, rows, cursor) in enumerate(GAPS):
        p = tmp / f"gap{i}.ttyrec.bz2"
        if case != "last record kept":
            # a trailing record that changes nothing, so an engine that drops the last record
            # (NLE) is judged on the case itself
            data += BEL_V2 if case.endswith("(v2)") else BEL_V1
        p.write_bytes(bz2.compress(data))
        try:
            ch, cu, _, _ = frames_of(name, p)
        except Exception:  # an engine that cannot read the case fails it
            res[case] = False
            continue
        ok = len(ch) > k
        if ok:
            got = _rows(ch[k])
            ok = all(got[r] == t for r, t in rows.items())
            if cursor is not None:
                ok = ok and tuple(int(v) for v in cu[k]) == cursor
        res[case] = bool(ok)
    return res


# ---- main ----------------------------------------------------------------------------------------

def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--games", type=int, default=3, help="NLE-recorded games to add")
    ap.add_argument("--steps", type=int, default=3000, help="random-action steps per game")
    ap.add_argument("--repeat", type=int, default=3, help="timed passes (best is reported)")
    ap.add_argument("--skip-slow", action="store_true", help="leave out pyte and pyavt+colour")
    args = ap.parse_args()
    d = nle_tests_dir()
    if d is None:
        sys.exit("nle (with its shipped test recordings) is needed: pip install nle==1.3.0")
    public = sorted(d.glob("*.ttyrec*.bz2"))
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        games = record_games(tmp / "games", args.games, args.steps) if args.games else []
        files = public + games
        engines = available()
        if args.skip_slow:
            engines = [e for e in engines if e not in ("pyte", "pyavt+colour")]
        nle_frames = sum(run_nle(f, False)[0] for f in files) if "nle" in engines else None
        speed = {}
        for e in engines:
            fn = speed_fn(e)
            for f in files[:2] + games[:1]:  # warm-up: imports, JIT cache, page cache
                fn(f)
            best = None
            for _ in range(args.repeat if e not in ("pyte", "pyavt+colour", "ldd-python") else 1):
                t = time.perf_counter()
                n = sum(fn(f) for f in files)
                dt = time.perf_counter() - t
                best = dt if best is None else min(best, dt)
            pub_t = time.perf_counter()
            npub = sum(fn(f) for f in public)
            pub_dt = time.perf_counter() - pub_t
            speed[e] = {"frames": n, "seconds": round(best, 4), "fps": round(n / best),
                        "nle_eq_fps": round(nle_frames / best) if nle_frames else None,
                        "public_fps": round(npub / pub_dt)}
        correct = {e: {"suite": suite(e, d), "gaps": gap_results(e, tmp)} for e in engines}

    print(f"files: {len(public)} public-server recordings (nle/tests) + {len(games)} NLE-recorded "
          f"games ({args.steps} random steps); one core; best of {args.repeat}")
    print(f"{'engine':14s} {'frames':>8s} {'sec':>8s} {'frames/s':>10s} {'nle-eq/s':>10s} "
          f"{'public f/s':>11s} {'suite':>7s} {'gaps':>7s}")
    for e in engines:
        s, c = speed[e], correct[e]
        su = f"{sum(c['suite'].values())}/{len(c['suite'])}"
        ga = f"{sum(c['gaps'].values())}/{len(c['gaps'])}"
        print(f"{e:14s} {s['frames']:8d} {s['seconds']:8.3f} {s['fps']:10d} "
              f"{(s['nle_eq_fps'] or 0):10d} {s['public_fps']:11d} {su:>7s} {ga:>7s}")
    print()
    print("failed checks:")
    for e in engines:
        bad = [k for part in ("suite", "gaps") for k, v in correct[e][part].items() if not v]
        print(f"  {e:14s} {', '.join(bad) if bad else '-'}")
    print(json.dumps({"files": [f.name for f in files], "speed": speed, "correctness": correct,
                      "nle_frames": nle_frames, "python": sys.version.split()[0],
                      "cpu_count": os.cpu_count()}))


if __name__ == "__main__":
    main()
