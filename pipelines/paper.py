"""The paper's comparison end to end, at a named budget: expert demonstrations (action-free) ->
a teacher (dynamics pretraining) -> every method x seed (`ldd-train rl`) -> `ldd-train compare`.

    python pipelines/paper.py --env messenger-stage1 \\
        --methods rl,ldd,ldd-no-init,ldd-no-distill,reward,inverse,vae --seeds 3 --budget cpu [--out DIR]

The two pretrained baselines are ``--method rl`` runs from an ``--init`` file, made here first:

* ``vae``: ``ldd-train pretrain --objective vae`` on the demonstrations (one for all seeds, as the
  teacher) -> ``ldd-train rl --method rl --init VAE/teacher.pt``;
* ``inverse`` (per seed): a base agent (``ldd-train rl --method rl``, exported) -> its rollouts with
  actions (``ldd-data ingest rollouts --policy BASE/policy.pt2 --with-actions``) -> ``ldd-train idm``
  -> ``ldd-data label`` of the action-free demonstrations -> ``ldd-train bc --labels`` ->
  ``ldd-train rl --method rl --init BC/agent.pt``.

``compare`` names those runs ``vae`` and ``inverse`` from what made their ``--init`` file (see
``ldd_train/analysis/curves.py:rl_method``), so they are not counted as tabula-rasa ``rl``.

Each stage runs the project's own commands (as a user would) and is skipped when its output is
complete: a dataset when it holds the episodes asked, a teacher when ``teacher.pt`` exists, a label
set when every shard is labelled, a run when its ``result.json`` exists (a started one is continued
with ``--resume``), the report when it is newer than every run. Killed at any point, the same
command carries on from there. The budget's preset (frames, batch, model size) is written to
``OUT/summary.json`` and the report's title.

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

# methods made here from several commands, each ending in an `ldd-train rl --method rl --init FILE` run
BASELINES = {"inverse": "base agent -> its rollouts -> ldd-train idm -> ldd-data label -> ldd-train bc -> rl",
             "vae": "ldd-train pretrain --objective vae -> rl --init VAE/teacher.pt"}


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
    base_frames: int        # inverse: RL frames of the base agent whose rollouts train the inverse model
    rollouts: int           # inverse: the base agent's episodes (actions logged)
    idm_steps: int          # inverse: optimiser steps of the inverse-dynamics model
    bc_steps: int           # inverse: optimiser steps of behavioural cloning of the labelled demos
    model_args: tuple[str, ...] = ()


BUDGETS = {
    "smoke": Budget(demos=16, pretrain_steps=4, pretrain_batch=4, seq_len=2, frames=64, eval_every=32,
                    eval_episodes=8, envs=4, unroll=8, actors=0, base_frames=64, rollouts=8, idm_steps=4,
                    bc_steps=4, model_args=("recurrent=false", "layers=1", "hidden=16", "channels=8", "emb=8",
                                "text_emb=8", "text_hidden=8")),
    "cpu": Budget(demos=10_000, pretrain_steps=3000, pretrain_batch=24, seq_len=8, frames=300_000,
                  eval_every=100_000, eval_episodes=400, envs=8, unroll=20, actors=0, base_frames=100_000,
                  rollouts=2000, idm_steps=2000, bc_steps=2000),
    # the paper: 10k expert demonstrations, 1e8 frames per run (upstream RTFM code), ~3 GPU-days each;
    # the pretraining sizes are ours (the paper gives ~2 GPU-days, not steps); the inverse model is fitted
    # on 10k rollouts of the base agent (the paper), whose frames and the idm / bc steps are ours
    "gpu": Budget(demos=10_000, pretrain_steps=30_000, pretrain_batch=64, seq_len=16, frames=100_000_000,
                  eval_every=5_000_000, eval_episodes=1000, envs=32, unroll=20, actors=0,
                  base_frames=10_000_000, rollouts=10_000, idm_steps=20_000, bc_steps=20_000),
}


def _opt(default, text: str):
    return field(default=default, metadata={"help": text})


@dataclass
class PaperConfig:
    """What to run; every field is the command-line option of the same name."""
    env: str = _opt("messenger-stage1", "environment id (ldd_envs), e.g. messenger-stage1, rtfm-s1-v0")
    methods: str = _opt("rl,ldd,ldd-no-init,ldd-no-distill,reward,inverse,vae", "comma-separated methods "
                        "(ldd-train rl's --method names, and the baselines inverse and vae)")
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
    """Run one stage's command, its output appended to ``log``; a failure ends the pipeline there (named
    after the script that runs it: paper.py, ablation.py)."""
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
        raise SystemExit(f"{Path(sys.argv[0]).name}: stage failed (exit {done.returncode}); see {log}:\n"
                         + "\n".join(tail))


def available_methods() -> set[str]:
    from ldd_train.rl.methods import METHODS
    return set(METHODS) | set(BASELINES)


def dataset_episodes(path: Path) -> int:
    try:
        return int(json.loads((path / "manifest.json").read_text())["counts"]["episodes"])
    except (OSError, ValueError, KeyError):
        return 0


def labelled(dataset: Path, name: str) -> bool:
    """Whether label set ``name`` covers every shard of ``dataset`` as its manifest is now (the same check
    the reader makes: shard list and step hashes)."""
    from ldd_data.format.files import DatasetError
    from ldd_data.label import label_set_summary
    try:
        manifest = json.loads((dataset / "manifest.json").read_text())
        return label_set_summary(dataset, name, manifest)["complete"]
    except (DatasetError, OSError, ValueError, KeyError, TypeError):   # not labelled yet, or half
        return False


def resume(run_dir: Path) -> list[str]:
    """``--resume`` where a run was started (the commands refuse to resume nothing)."""
    return ["--resume"] if (run_dir / "config.json").exists() else []


class Stages:
    """The stages of one pipeline: each runs one command unless its output is complete; ``done``
    records what each did, for the summary."""

    def __init__(self, cfg: PaperConfig, out: Path):
        self.cfg, self.b, self.out = cfg, BUDGETS[cfg.budget], out
        self.demos, self.logs = out / "demos", out / "logs"
        self.small = [a for kv in self.b.model_args for a in ("--model-args", kv)]
        self.done: dict[str, str] = {}

    def stage(self, name: str, complete: str | None, cmd: list[str], what: str) -> None:
        """Run ``cmd`` unless ``complete`` (the reason it is skipped) says the output is there."""
        if complete:
            self.done[name] = f"skipped ({complete})"
            return
        print(f"{name}: {what}", flush=True)
        run(cmd, self.logs / f"{name}.log")
        self.done[name] = "ran"

    def demonstrations(self) -> None:
        b, env = self.b, self.cfg.env
        self.stage("demonstrations", "complete" if dataset_episodes(self.demos) >= b.demos else None,
                   ldd_data("ingest", "rollouts", "--env", env, "--policy", "expert", "--episodes", b.demos,
                            "--split", "train", "--out", self.demos),
                   f"{b.demos} expert episodes of {env}")

    def pretrain(self, name: str, d: Path, objective: str = "dynamics") -> Path:
        b = self.b
        self.stage(name, "teacher.pt exists" if (d / "teacher.pt").is_file() else None,
                   ldd_train("pretrain", "--dataset", self.demos, "--objective", objective, "--out", d,
                             "--steps", b.pretrain_steps, "--batch-size", b.pretrain_batch,
                             "--seq-len", b.seq_len, "--lr", "1e-3", "--eval-every",
                             max(1, b.pretrain_steps // 2), "--checkpoint-every", b.pretrain_steps,
                             "--device", self.cfg.device,
                             "--no-progress", *self.small, *resume(d)),
                   f"{b.pretrain_steps} pretraining steps ({objective})")
        return d / "teacher.pt"

    def rl(self, name: str, d: Path, seed: int, method: str = "rl", start: tuple = (), frames: int = 0,
           export: bool = False) -> None:
        """One ``ldd-train rl`` run; ``start``: its --teacher / --init options."""
        b, cfg = self.b, self.cfg
        frames = frames or b.frames
        finished = (d / "result.json").is_file() and (not export or (d / "policy.pt2").is_file())
        self.stage(name, "result.json exists" if finished else None,
                   ldd_train("rl", "--env", cfg.env, "--method", method, *start, "--algo", cfg.algo,
                             "--actors", b.actors, "--envs-per-actor", b.envs, "--unroll", b.unroll,
                             "--frames", frames, "--seed", seed, "--eval-every", b.eval_every,
                             "--eval-episodes", b.eval_episodes, "--device", cfg.device,
                             *([] if export else ["--no-export"]), "--no-progress", *self.small, "--out", d,
                             *resume(d)),
                   f"{frames:,} frames")

    def inverse(self, seed: int) -> Path:
        """The inverse baseline up to its clone (``agent.pt``, returned): a base agent, its rollouts
        with actions, the inverse model, the demonstrations labelled with it, their clone."""
        b, cfg, d = self.b, self.cfg, (self.out / "inverse" / f"s{seed}").resolve()
        base, rollouts, idm, bc = d / "base", d / "rollouts", d / "idm", d / "bc"
        self.rl(f"inverse-s{seed}.base", base, seed, frames=b.base_frames, export=True)
        # the environment's actions, not only those the base agent happened to play
        n_actions = json.loads((base / "config.json").read_text())["n_actions"]
        have = dataset_episodes(rollouts) >= b.rollouts
        self.stage(f"inverse-s{seed}.rollouts", "complete" if have else None,
                   ldd_data("ingest", "rollouts", "--env", cfg.env, "--policy", base / "policy.pt2",
                            "--episodes", b.rollouts, "--with-actions", "--seed", seed, "--out", rollouts),
                   f"{b.rollouts} episodes of the base agent, actions logged")
        train = ["--n-actions", n_actions, "--batch-size", b.pretrain_batch, "--seed", seed,
                 "--device", cfg.device, "--no-progress", *self.small]
        self.stage(f"inverse-s{seed}.idm", "idm.pt exists" if (idm / "idm.pt").is_file() else None,
                   ldd_train("idm", "--dataset", rollouts, "--out", idm, "--steps", b.idm_steps,
                             "--seq-len", max(2, b.seq_len), *train, *resume(idm)),
                   f"{b.idm_steps} inverse-dynamics steps")
        name = f"idm-s{seed}"
        self.stage(f"inverse-s{seed}.label", "every step labelled" if labelled(self.demos, name) else None,
                   ldd_data("label", self.demos, "--model", idm, "--name", name),
                   f"the demonstrations' actions inferred into label set {name}")
        self.stage(f"inverse-s{seed}.bc", "agent.pt exists" if (bc / "agent.pt").is_file() else None,
                   ldd_train("bc", "--dataset", self.demos, "--labels", name, "--out", bc,
                             "--steps", b.bc_steps, "--seq-len", b.seq_len, *train, *resume(bc)),
                   f"{b.bc_steps} behavioural-cloning steps on label set {name}")
        return bc / "agent.pt"


def pipeline(cfg: PaperConfig) -> dict:
    b = BUDGETS[cfg.budget]
    out = Path(cfg.out or f"runs/paper-{cfg.env}-{cfg.budget}")
    methods = [m.strip() for m in cfg.methods.split(",") if m.strip()]
    known = available_methods()
    unknown = [m for m in methods if m not in known]
    if unknown:
        raise SystemExit(f"paper.py: unknown --methods {', '.join(unknown)}; "
                         f"known: {', '.join(sorted(known))}")
    st = Stages(cfg, out)
    t0 = time.time()
    st.demonstrations()
    teacher = st.pretrain("teacher", out / "teacher") if set(methods) - {"rl", *BASELINES} else None
    vae = st.pretrain("vae-teacher", (out / "vae-teacher").resolve(), "vae") if "vae" in methods else None
    runs = out / "rl"
    for m in methods:
        for seed in range(cfg.seeds):
            name = f"{m}-s{seed}"
            if m == "inverse":
                start = ("--init", st.inverse(seed))
            elif m == "vae":
                start = ("--init", vae)
            else:
                start = () if m == "rl" else ("--teacher", teacher)
            st.rl(name, runs / name, seed, "rl" if m in BASELINES else m, start)

    report = Path(cfg.report or out / "report")
    done = sorted(p for p in runs.glob("*-s*") if (p / "result.json").is_file()) if runs.exists() else []
    newest = max((p.joinpath("eval.csv").stat().st_mtime for p in done if (p / "eval.csv").exists()),
                 default=0)
    if done and (report / "report.json").is_file() and (report / "report.json").stat().st_mtime > newest:
        st.done["compare"] = "skipped (report newer than every run)"
    elif done:
        title = (f"{cfg.env}, budget {cfg.budget}: {', '.join(methods)} x "
                 f"{cfg.seeds} seed{'s' if cfg.seeds != 1 else ''}")
        run(ldd_train("compare", *done, "--out", report, "--title", title), st.logs / "compare.log")
        st.done["compare"] = "ran"
    summary = {"config": asdict(cfg), "budget": asdict(b), "out": str(out), "report": str(report),
               "stages": st.done, "seconds": round(time.time() - t0, 1)}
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
