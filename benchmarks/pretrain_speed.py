"""NetHack dynamics pretraining speed on CPU: training frames per second of our model against the
upstream design's head, and ours with torch.compile, channels-last and bfloat16 autocast, each on/off.

    python benchmarks/pretrain_speed.py [--dataset DIR] [--batch-size 4] [--seq-len 8] [--rounds 3]
                                        [--compile-timeout 300] [--no-compile]

Every variant trains from the same initial weights on the same batches (real NLE games: recorded
and ingested into a temporary dataset unless --dataset is given), one training step (forward,
cross-entropy, backward, AdamW) at a time; rounds interleave the variants so machine load hits them
alike. ``upstream`` is our encoder with the upstream LDD dynamics head, ``Linear(512, 24*80*256)``
on a 512-d projection of the representation (252M parameters). A variant is *correct* when its loss
on the first batch matches the plain float32 model's (within 2% for bfloat16, 1e-4 otherwise) and
*as accurate* when its held-out-batch cell accuracy after the timed steps is within 0.002 of plain.

torch.compile runs in a child process of its own with a time limit (``--compile-timeout``): its
compilation can take many minutes on a loaded CPU, or never end. The child times the plain model
and the compiled one in interleaved rounds of its own (same weights, same batches), so its ratio is
measured within one process; the compile time (the first training step, and the first evaluation,
which compiles an inference graph) is reported apart from the steady-state frames/s. A child that
runs out of time is killed and the variant reads "did not finish in N s".
Last line: one JSON object.
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
from torch import nn

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


class UpstreamHead(nn.Module):
    """The upstream dynamics head: rep -> 512 -> one logit per cell and class (no copy prior)."""

    def __init__(self, rep_dim: int, rows: int = 24, cols: int = 80, classes: int = 256):
        super().__init__()
        self.shape = (rows, cols, classes)
        self.proj = nn.Linear(rep_dim, 512)
        self.out = nn.Linear(512, rows * cols * classes)

    def forward(self, rep: torch.Tensor) -> torch.Tensor:
        return self.out(torch.relu(self.proj(rep))).view(*rep.shape[:-1], *self.shape)


class UpstreamModel(nn.Module):
    """Our encoder with the upstream head, with the DynamicsModel call signature."""

    def __init__(self, ours):
        super().__init__()
        self.encoder = copy.deepcopy(ours.encoder)
        self.head = UpstreamHead(self.encoder.rep_dim)
        self.inputs, self.target = ours.inputs, ours.target

    def regions(self) -> dict:
        return {}

    def forward(self, obs, state=None, done=None, last: int = 0):
        out = self.encoder(obs, state, done)
        rep = out.rep[:, -last:] if last else out.rep
        return self.head(rep), out


def dataset(args) -> str:
    if args.dataset:
        return args.dataset
    from ldd_data.sources.nethack.record import record
    from ldd_data.sources.nethack.recordings import ingest_ttyrec
    tmp = Path(tempfile.mkdtemp(prefix="pretrain-speed-"))
    record(tmp / "rec", args.games, "walk", 0, 300, progress=False)
    ingest_ttyrec([tmp / "rec"], tmp / "ds", progress=False)
    return str(tmp / "ds")


def batches(path: str, args):
    import ldd_data
    from ldd_train.config import PretrainConfig
    from ldd_train.data import WindowStream
    from ldd_train.loops.pretrain import choose_fields, field_infos
    ds = ldd_data.open(path)
    cfg = PretrainConfig(dataset=path)
    encoder, target, step, episode = choose_fields(ds, cfg)
    s = WindowStream(ds, batch_size=args.batch_size, seq_len=args.seq_len + 1, fields=step,
                     episode_text=episode, seed=0, mode="random", num_batches=args.steps + 1, prefetch=0)
    out = list(s)
    return encoder, target, field_infos(s, episode), out[:-1], out[-1]


def train_steps(model, opt, data, target, autocast: bool) -> tuple[float, float]:
    """Seconds and frames of one pass of training steps over ``data``."""
    from ldd_train.evaluation import batch_terms
    frames, t0 = 0.0, time.perf_counter()
    for b in data:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
            terms = batch_terms(model, b, target, model.inputs, 0, None, "cpu")
        opt.zero_grad(set_to_none=True)
        terms["loss"].float().backward()
        opt.step()
        frames += float(b["mask"][:, 1:].sum())
    return time.perf_counter() - t0, frames


@torch.no_grad()
def score(model, batch, target, autocast: bool) -> dict:
    from ldd_train.evaluation import batch_terms
    model.eval()
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
        t = batch_terms(model, batch, target, model.inputs, 0, None, "cpu")
    model.train()
    return {"loss": float(t["loss"]), "cell_acc": float(t["cell_acc"]), "copy_acc": float(t["copy_acc"])}


def compile_child(args) -> dict:
    """The torch.compile variant, timed against the plain model in this process (see the docstring)."""
    import torch._inductor.config as inductor
    from ldd_train.models import DynamicsModel
    from ldd_train.optimisation import make_optimizer
    inductor.compile_threads = 1  # no pool of compile workers on a small, shared machine
    encoder, target, infos, data, held = batches(args.dataset, args)
    torch.manual_seed(0)
    plain = DynamicsModel(encoder, infos, target)
    model = copy.deepcopy(plain)
    run = torch.compile(model)
    out = {}
    t = time.perf_counter()
    train_steps(run, make_optimizer(model, 0.0, 0.0), data[:1], target, False)  # lr 0: weights unchanged
    out["compile_s"] = round(time.perf_counter() - t, 2)
    t = time.perf_counter()
    out["first_loss"] = score(run, data[0], target, False)["loss"]
    out["eval_compile_s"] = round(time.perf_counter() - t, 2)
    out["plain_first_loss"] = score(plain, data[0], target, False)["loss"]
    opts = {"plain": (plain, make_optimizer(plain, 3e-4, 0.0)),
            "compiled": (run, make_optimizer(model, 3e-4, 0.0))}
    rates: dict[str, list[float]] = {n: [] for n in opts}
    for _ in range(args.rounds):
        for name, (m, opt) in opts.items():
            dt, frames = train_steps(m, opt, data, target, False)
            rates[name].append(frames / dt)
    out["frames_per_s"] = round(statistics.median(rates["compiled"]), 2)
    out["plain_frames_per_s"] = round(statistics.median(rates["plain"]), 2)
    out["ratio_to_ours"] = round(out["frames_per_s"] / out["plain_frames_per_s"], 3)
    out["held_out_batch"] = score(run, held, target, False)
    out["plain_held_out_batch"] = score(plain, held, target, False)
    return out


def run_compile_child(args, path: str) -> dict:
    """compile_child in a subprocess, killed after args.compile_timeout seconds."""
    cmd = [sys.executable, __file__, "--compile-child", "--dataset", path,
           "--batch-size", str(args.batch_size), "--seq-len", str(args.seq_len), "--steps", str(args.steps),
           "--rounds", str(args.rounds), "--threads", str(args.threads)]
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        stdout, stderr = proc.communicate(timeout=args.compile_timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # the child and any compile workers it started
        proc.communicate()
        return {"error": f"did not finish in {args.compile_timeout} s (compiling, then "
                         f"{args.rounds} rounds of {args.steps} steps)"}
    if proc.returncode != 0:  # no compiler, or inductor refuses the model: say so, go on
        last = (stderr.strip().splitlines() or ["no output"])[-1]
        return {"error": f"exit {proc.returncode}: {last[:200]}"}
    out = json.loads(stdout.strip().splitlines()[-1])
    out["child_s"] = round(time.perf_counter() - t, 1)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default="", help="a NetHack dataset (default: record and ingest --games)")
    ap.add_argument("--games", type=int, default=4)
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--seq-len", type=int, default=8)
    ap.add_argument("--steps", type=int, default=3, help="training steps per variant per round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--no-upstream", action="store_true", help="skip the 252M-parameter upstream head")
    ap.add_argument("--no-compile", action="store_true", help="skip torch.compile (needs a C++ compiler)")
    ap.add_argument("--compile-timeout", type=int, default=300,
                    help="seconds the torch.compile child may take in all (compiling and its rounds)")
    ap.add_argument("--compile-child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.compile_child:
        print(json.dumps(compile_child(args)))
        return
    from ldd_train.models import DynamicsModel
    from ldd_train.optimisation import make_optimizer
    path = dataset(args)
    encoder, target, infos, data, held = batches(path, args)
    torch.manual_seed(0)
    plain = DynamicsModel(encoder, infos, target)
    first = score(plain, data[0], target, False)
    variants = {"ours": {}, "ours+channels_last": {"channels_last": True},
                "ours+bf16_autocast": {"autocast": True}}
    if not args.no_upstream:
        variants["upstream_head"] = {"upstream": True}
    runs, report = {}, {}
    for name, opts in variants.items():
        model = UpstreamModel(plain) if opts.get("upstream") else copy.deepcopy(plain)
        if opts.get("channels_last"):
            model = model.to(memory_format=torch.channels_last)
        run = model
        runs[name] = (model, run, make_optimizer(model, 3e-4, 0.0), opts)
        first_loss = score(run, data[0], target, opts.get("autocast", False))["loss"]
        report.setdefault(name, {})["first_loss"] = first_loss
    rates: dict[str, list[float]] = {n: [] for n in runs}
    for r in range(args.rounds):
        for name, (_, run, opt, opts) in runs.items():
            dt, frames = train_steps(run, opt, data, target, opts.get("autocast", False))
            rates[name].append(frames / dt)
            print(f"round {r + 1}: {name:20s} {frames / dt:8.1f} frames/s", flush=True)
    base = statistics.median(rates["ours"])
    for name, (_, run, _, opts) in runs.items():
        fps = statistics.median(rates[name])
        report[name].update({"frames_per_s": round(fps, 2), "ratio_to_ours": round(fps / base, 3),
                             "held_out_batch": score(run, held, target, opts.get("autocast", False))})
        if not opts.get("upstream"):   # another model: its loss and accuracy are not ours to match
            judge(report[name], first["loss"], report["ours"]["held_out_batch"], opts.get("autocast", False))
    good = [n for n in runs if report[n].get("correct") and report[n].get("as_accurate")]
    if not args.no_compile:  # after the others: its child has the machine to itself
        print(f"ours+compile: a child process, at most {args.compile_timeout} s ...", flush=True)
        c = report["ours+compile"] = run_compile_child(args, path)
        if "error" not in c:
            judge(c, c["plain_first_loss"], c["plain_held_out_batch"], False)
            print(f"ours+compile: compile {c['compile_s']} s (+ {c['eval_compile_s']} s for evaluation), "
                  f"then {c['frames_per_s']} frames/s against {c['plain_frames_per_s']} plain in the same "
                  f"process (ratio {c['ratio_to_ours']})", flush=True)
            if c["correct"] and c["as_accurate"]:
                good.append("ours+compile")  # its ratio is to the plain model timed beside it
        else:
            print(f"ours+compile: {c['error']}", flush=True)
    fastest = max(good, key=lambda n: report[n]["ratio_to_ours"])
    params = parameters({n: m for n, (m, _, _, _) in runs.items()}, report)
    for line in table(report):
        print(line)
    print(json.dumps({"benchmark": "pretrain_speed", "batch_size": args.batch_size, "seq_len": args.seq_len,
                      "threads": args.threads, "rounds": args.rounds, "parameters": params,
                      "variants": report, "fastest_correct": fastest,
                      "upstream_ratio": report.get("upstream_head", {}).get("ratio_to_ours")}))


def parameters(models: dict, report: dict) -> dict[str, int]:
    """Parameters of each variant that ran (the compiled one is the plain model's)."""
    params = {n: sum(p.numel() for p in m.parameters()) for n, m in models.items()}
    if "ours+compile" in report:
        params["ours+compile"] = params["ours"]
    return params


def table(report: dict) -> list[str]:
    """One line a variant: frames/s, ratio to ours, held-out cell accuracy and the verdict (the
    JSON line holds the rest)."""
    lines = [f"{'variant':20s} {'frames/s':>9s} {'ratio':>6s} {'held-out acc':>12s}  verdict"]
    for name, r in report.items():
        if "error" in r:
            lines.append(f"{name:20s} {'-':>9s} {'-':>6s} {'-':>12s}  {r['error']}")
            continue
        verdict = ("another model" if "correct" not in r else
                   ", ".join(("correct" if r["correct"] else "NOT correct",
                              "as accurate" if r["as_accurate"] else "NOT as accurate")))
        lines.append(f"{name:20s} {r['frames_per_s']:9.1f} {r['ratio_to_ours']:6.3f} "
                     f"{r['held_out_batch']['cell_acc']:12.4f}  {verdict}")
    return lines


def judge(r: dict, plain_first_loss: float, plain_held: dict, autocast: bool) -> None:
    """Set ``r``'s ``correct`` (its first-batch loss within 2% of the plain model's for bfloat16,
    1e-4 otherwise) and ``as_accurate`` (held-out cell accuracy within 0.002 of plain)."""
    tol = 0.02 * abs(plain_first_loss) if autocast else 1e-4 * max(1.0, abs(plain_first_loss))
    r["correct"] = abs(r["first_loss"] - plain_first_loss) <= tol
    r["as_accurate"] = r["held_out_batch"]["cell_acc"] >= plain_held["cell_acc"] - 0.002


if __name__ == "__main__":
    main()
