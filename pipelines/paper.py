"""The paper's comparison end to end, at a named budget: expert demonstrations (action-free) ->
a teacher (dynamics pretraining) -> every method x seed (`ldd-train rl`) -> `ldd-train compare`.

    python pipelines/paper.py --env messenger-stage1 --methods rl,ldd,ldd-no-init,ldd-no-distill,reward \\
        --seeds 3 --budget cpu [--out runs/paper]

Each stage runs the project's own commands (as a user would) and is skipped when its output is
complete: the dataset when it holds the episodes asked, the teacher when ``teacher.pt`` exists, a
run when its ``result.json`` exists (a started one is continued with ``--resume``), the report when
it is newer than every run. Killed at any point, the same command carries on from there. The
budget's preset (frames, batch, model size) is written to ``OUT/summary.json`` and the report's
title. Methods the toolkit does not have yet (``inverse``, ``vae``: being built) are listed as not
available and skipped, not guessed at.

Budgets: ``smoke`` (seconds per stage: it runs in the test suite), ``cpu`` (the honest CPU result:
tens of minutes per run, as ``pipelines/rl-messenger.sh``), ``gpu`` (the paper's scale; give
``--device cuda``).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

PLANNED = {"inverse": "inverse dynamics labelling + behavioural cloning (ldd-train idm / label)",
           "vae": "the VAE baseline"}


@dataclass(frozen=True)
class Budget:
    """A named preset of sizes: everything that makes a run cheap or expensive."""
    demos: int              # expert episodes recorded for the teacher
    pretrain_steps: int
    pretrain_batch: int
    seq_len: int
    frames: int             # RL frames per run
    eval_every: int
    eval_episodes: int
    envs: int               # environments per actor (PPO: in total)
    unroll: int
    actors: int             # IMPALA actor processes (0 with PPO)
    model_args: tuple[str, ...] = ()


BUDGETS = {
    "smoke": Budget(demos=16, pretrain_steps=4, pretrain_batch=4, seq_len=2, frames=64, eval_every=32,
                    eval_episodes=8, envs=4, unroll=8, actors=0,
                    model_args=("recurrent=false", "layers=1", "hidden=16", "channels=8", "emb=8",
                                "text_emb=8", "text_hidden=8")),
    "cpu": Budget(demos=10_000, pretrain_steps=3000, pretrain_batch=24, seq_len=8, frames=300_000,
                  eval_every=100_000, eval_episodes=400, envs=8, unroll=20, actors=0),
    # the paper: 10k expert demonstrations, 1e8 frames per run (upstream RTFM code), ~3 GPU-days each;
    # the pretraining sizes are ours (the paper gives ~2 GPU-days, not steps)
    "gpu": Budget(demos=10_000, pretrain_steps=30_000, pretrain_batch=64, seq_len=16, frames=100_000_000,
                  eval_every=5_000_000, eval_episodes=1000, envs=32, unroll=20, actors=0),
}


def _opt(default, text: str):
    return field(default=default, metadata={"help": text})


@dataclass
class PaperConfig:
    """What to run; every field is the command-line option of the same name."""
    env: str = _opt("messenger-stage1", "environment id (ldd_envs), e.g. messenger-stage1, rtfm-s1-v0")
    methods: str = _opt("rl,ldd,ldd-no-init,ldd-no-distill,reward", "comma-separated methods "
                        "(rl, ldd, ldd-no-init, ldd-no-distill, reward; inverse and vae when they exist)")
    seeds: int = _opt(3, "seeds per method (0 .. seeds-1)")
    budget: str = _opt("cpu", "smoke | cpu | gpu (the presets in BUDGETS)")
    out: str = _opt("", "folder of everything (default runs/paper-<env>-<budget>)")
    algo: str = _opt("ppo", "RL learner: ppo (the paper's) | impala")
    device: str = _opt("cpu", "learner device: cpu | cuda")
    report: str = _opt("", "report folder (default OUT/report)")


def ldd_data(*args) -> list[str]:
    return [sys.executable, "-m", "ldd_envs.commands", *map(str, args)]


def ldd_train(*args) -> list[str]:
    return [sys.executable, "-m", "ldd_train.cli", *map(str, args)]


def run(cmd: list[str], log: Path) -> None:
    """Run one stage's command, its output appended to ``log``; a failure ends the pipeline there."""
    log.parent.mkdir(parents=True, exist_ok=True)
    shown = " ".join(cmd[2:] if cmd[1] == "-m" else cmd)
    print(f"  $ {shown}", flush=True)
    with open(log, "a") as f:
        f.write(f"$ {shown}\n")
        f.flush()
        env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
        done = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=env)
    if done.returncode:
        tail = log.read_text().splitlines()[-5:]
        raise SystemExit(f"paper.py: stage failed (exit {done.returncode}); see {log}:\n" + "\n".join(tail))


def available_methods() -> set[str]:
    from ldd_train.rl.methods import METHODS
    return set(METHODS)


def dataset_episodes(path: Path) -> int:
    try:
        return int(json.loads((path / "manifest.json").read_text())["counts"]["episodes"])
    except (OSError, ValueError, KeyError):
        return 0


def pipeline(cfg: PaperConfig) -> dict:
    b = BUDGETS[cfg.budget]
    out = Path(cfg.out or f"runs/paper-{cfg.env}-{cfg.budget}")
    logs = out / "logs"
    methods = [m.strip() for m in cfg.methods.split(",") if m.strip()]
    known = available_methods()
    unknown = [m for m in methods if m not in known and m not in PLANNED]
    if unknown:
        raise SystemExit(f"paper.py: unknown --methods {', '.join(unknown)}; known: "
                         f"{', '.join(sorted(known))} (planned: {', '.join(PLANNED)})")
    missing = [m for m in methods if m not in known]
    for m in missing:
        print(f"{m}: not available yet ({PLANNED[m]} is being built; `ldd-train rl --method {m}` does not "
              "exist): skipped", flush=True)
    stages: dict[str, str] = {}
    t0 = time.time()

    demos = out / "demos"
    if dataset_episodes(demos) >= b.demos:
        stages["demonstrations"] = "skipped (complete)"
    else:
        print(f"demonstrations: {b.demos} expert episodes of {cfg.env}", flush=True)
        run(ldd_data("ingest", "rollouts", "--env", cfg.env, "--policy", "expert", "--episodes", b.demos,
                     "--split", "train", "--out", demos), logs / "demos.log")
        stages["demonstrations"] = "ran"

    teacher = out / "teacher"
    small = [a for kv in b.model_args for a in ("--model-args", kv)]
    if (teacher / "teacher.pt").is_file():
        stages["teacher"] = "skipped (teacher.pt exists)"
    else:
        print(f"teacher: {b.pretrain_steps} pretraining steps", flush=True)
        resume = ["--resume"] if (teacher / "config.json").exists() else []
        run(ldd_train("pretrain", "--dataset", demos, "--out", teacher, "--steps", b.pretrain_steps,
                      "--batch-size", b.pretrain_batch, "--seq-len", b.seq_len, "--lr", "1e-3",
                      "--eval-every", max(1, b.pretrain_steps // 2), "--checkpoint-every", b.pretrain_steps,
                      "--device", cfg.device, "--no-progress", *small, *resume), logs / "teacher.log")
        stages["teacher"] = "ran"

    runs = out / "rl"
    for m in (m for m in methods if m in known):
        for seed in range(cfg.seeds):
            name = f"{m}-s{seed}"
            d = runs / name
            if (d / "result.json").is_file():
                stages[name] = "skipped (result.json exists)"
                continue
            print(f"{name}: {b.frames:,} frames", flush=True)
            resume = ["--resume"] if (d / "config.json").exists() else []
            with_teacher = [] if m == "rl" else ["--teacher", teacher]
            run(ldd_train("rl", "--env", cfg.env, "--method", m, *with_teacher, "--algo", cfg.algo,
                          "--actors", b.actors, "--envs-per-actor", b.envs, "--unroll", b.unroll,
                          "--frames", b.frames, "--seed", seed, "--eval-every", b.eval_every,
                          "--eval-episodes", b.eval_episodes, "--device", cfg.device, "--no-export",
                          "--no-progress", *small, "--out", d, *resume), logs / f"{name}.log")
            stages[name] = "ran"

    report = Path(cfg.report or out / "report")
    done = sorted(p for p in runs.glob("*-s*") if (p / "result.json").is_file()) if runs.exists() else []
    newest = max((p.joinpath("eval.csv").stat().st_mtime for p in done if (p / "eval.csv").exists()),
                 default=0)
    if done and (report / "report.json").is_file() and (report / "report.json").stat().st_mtime > newest:
        stages["compare"] = "skipped (report newer than every run)"
    elif done:
        title = (f"{cfg.env}, budget {cfg.budget}: {', '.join(m for m in methods if m in known)} x "
                 f"{cfg.seeds} seed{'s' if cfg.seeds != 1 else ''}")
        run(ldd_train("compare", *done, "--out", report, "--title", title), logs / "compare.log")
        stages["compare"] = "ran"
    summary = {"config": asdict(cfg), "budget": asdict(b), "out": str(out), "report": str(report),
               "stages": stages, "not_available": {m: PLANNED[m] for m in missing},
               "seconds": round(time.time() - t0, 1)}
    if (report / "report.json").is_file():
        rep = json.loads((report / "report.json").read_text())
        groups = rep["sections"].get("rl", {}).get("groups", {})
        summary["final_win_rate"] = {g: s["eval_win_rate"]["final"] for g, s in groups.items()
                                     if "eval_win_rate" in s}
    tmp = out / ".summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=1) + "\n")
    tmp.replace(out / "summary.json")
    print(f"\n{cfg.env}, budget {cfg.budget} ({b.frames:,} frames per run), {cfg.seeds} seed(s): "
          f"held-out win rate at the end, IQM [95% CI] over seeds")
    for g, e in summary.get("final_win_rate", {}).items():
        print(f"  {g:<16} {e['iqm']:.3f} [{e['ci_low']:.3f}, {e['ci_high']:.3f}]  ({e['runs']} runs)")
    for m in missing:
        print(f"  {m:<16} not available yet")
    print(f"report: {report / 'report.md'}; summary: {out / 'summary.json'}")
    return summary


def parse_args(argv=None) -> PaperConfig:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    for f in fields(PaperConfig):
        ap.add_argument("--" + f.name.replace("_", "-"), type=type(f.default), default=f.default,
                        help=f.metadata["help"] + " (default: %(default)s)")
    cfg = PaperConfig(**vars(ap.parse_args(argv)))
    if cfg.budget not in BUDGETS:
        ap.error(f"--budget {cfg.budget!r}: one of {', '.join(BUDGETS)}")
    if cfg.seeds < 1:
        ap.error("--seeds must be at least 1")
    return cfg


if __name__ == "__main__":
    pipeline(parse_args())
