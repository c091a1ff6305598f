"""What both learners share around their loops: the resolved config and run directory, the
teacher (its identity, its fit to the environment), the agent, the observation converter, the
optimiser, checkpoints and metric columns.

A learner reads: ``setup = prepare(cfg, resume, changed)``, then builds its agent with
``setup.new_agent()`` and converts observations with ``setup.convert``.
"""
from __future__ import annotations

import dataclasses
import hashlib
import logging
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from collections.abc import Callable

import torch

from .. import __version__
from ..config import from_dict, to_dict
from ..runs import RunDir
from .config import RLConfig
from .envs import make_env
from .methods import METHODS, needs_teacher, resolve_method

log = logging.getLogger(__name__)

# settings a resumed run may change; any other difference is refused
RESUMABLE_CHANGES = {"frames", "export", "eval_every", "eval_episodes", "eval_envs", "checkpoint_every",
                     "log_every",
                     "progress", "threads", "device", "keep_checkpoints", "actors"}
TRAIN_COLUMNS = ["frames", "updates", "episodes", "return", "win_rate", "length", "loss", "policy_loss",
                 "baseline_loss", "entropy", "distill_loss", "shaping", "clip_fraction", "approx_kl", "lr",
                 "frames_per_s", "learner_s", "actor_wait_s", "elapsed_s"]


def sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def teacher_file(path: str) -> Path:
    p = Path(path)
    if p.is_dir():
        p = p / "teacher.pt"
    if not p.is_file():
        raise FileNotFoundError(f"--teacher {path}: no teacher file there (expected a pretraining run "
                                f"directory with teacher.pt, or the file itself)")
    return p


@dataclass
class Setup:
    cfg: RLConfig
    run: RunDir
    start: int | None                        # checkpoint step to resume from
    n_actions: int
    teacher: Any = None                      # the frozen teacher (models.agent.FrozenTeacher) or None
    teacher_model: Any = None                # its DynamicsModel
    teacher_extra: dict = field(default_factory=dict)
    teacher_info: dict = field(default_factory=dict)
    convert: Callable[[list], dict] = None   # observations (env dicts) -> agent tensors [E, ...]
    agent_factory: Callable[[], Any] = None

    def new_agent(self):
        return self.agent_factory()


def resolve_config(cfg: RLConfig, changed: set[str], resume: bool) -> tuple[RLConfig, RunDir, int | None]:
    out = cfg.out or f"runs/rl-{cfg.env}-{cfg.method}-s{cfg.seed}"
    cfg = dataclasses.replace(cfg, out=out)
    run = RunDir(out)
    step = run.last_step()
    if step is not None and not resume:
        raise FileExistsError(f"{out} already holds a run (checkpoint {step}); pass --resume to continue it "
                              f"or choose another --out")
    if resume and (run.path / "config.json").exists():
        saved = from_dict(RLConfig, run.read_json("config.json")["config"])
        fresh = resolve_method(dataclasses.replace(cfg, **{k: getattr(saved, k) for k in ("env", "method")
                                                            if k not in changed}))
        clash = {k: (getattr(saved, k), getattr(fresh, k)) for k in changed - RESUMABLE_CHANGES - {"out"}
                 if getattr(saved, k) != getattr(fresh, k)}
        if clash:
            raise ValueError(f"--resume: these settings differ from the saved run {out}: "
                             + ", ".join(f"{k} (saved {a!r}, now {b!r})" for k,
                                         (a, b) in sorted(clash.items())))
        cfg = dataclasses.replace(saved, **{k: getattr(cfg, k) for k in changed & RESUMABLE_CHANGES})
    else:
        cfg = resolve_method(cfg)
    return cfg, run, step if resume else None


def prepare(cfg: RLConfig, resume: bool = False, changed: set[str] | None = None) -> Setup:
    if not cfg.env and not resume:
        raise ValueError("--env is required (an ldd_envs id)")
    cfg, run, start = resolve_config(cfg, set(changed or ()), resume)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    probe = make_env(cfg.env, cfg.train_split, cfg.env_args)   # unknown ids raise KeyError listing the known
    n_actions = int(probe.action_space.n)
    setup = Setup(cfg, run, start, n_actions)
    if needs_teacher(cfg) and not cfg.teacher:
        m = METHODS[cfg.method]
        raise ValueError(f"--method {cfg.method} ({m.paper}) needs --teacher RUN_DIR_OR_teacher.pt "
                         f"(a pretraining run of ldd-train pretrain)")
    if cfg.teacher:
        # every method given a teacher takes its architecture, fields and vocabularies, so the methods
        # of one comparison differ only in what the preset says (rl: fresh weights, no distillation)
        _attach_teacher(setup, probe)
    _attach_agent(setup, probe)
    if hasattr(probe, "close"):
        probe.close()
    return setup


def _attach_teacher(setup: Setup, probe) -> None:
    from ..models import load_teacher
    from ..models.agent import FrozenTeacher
    path = teacher_file(setup.cfg.teacher)
    model, extra = load_teacher(path)
    setup.teacher_model, setup.teacher_extra = model, extra
    setup.teacher = FrozenTeacher(model)
    setup.teacher_info = {"path": str(path.resolve()), "sha256": sha256(path), "spec": model.spec(),
                          "dataset": extra.get("dataset"), "steps": extra.get("steps")}


def _attach_agent(setup: Setup, probe) -> None:
    from ..models.agent import Agent
    from . import observations
    cfg = setup.cfg
    obs, _ = probe.reset(seed=0)
    conv = observations.for_agent(probe, obs, teacher=setup.teacher_model,
                                  vocabs=setup.teacher_extra.get("vocabs"),
                                  text_len=cfg.text_len or 32, episode_text_len=cfg.episode_text_len or 128,
                                  seed=cfg.seed)
    setup.convert = conv
    teacher, n = setup.teacher_model, setup.n_actions

    def factory():
        torch.manual_seed(cfg.seed)
        if teacher is not None:
            return Agent.from_teacher(teacher, n, init=cfg.init == "teacher")
        return Agent.for_fields(conv.fields, n, settings=cfg.model_args)
    setup.agent_factory = factory


def make_optimizer(cfg: RLConfig, params) -> torch.optim.Optimizer:
    if cfg.optimizer == "rmsprop":
        return torch.optim.RMSprop(params, lr=cfg.lr, alpha=cfg.rmsprop_alpha, eps=cfg.optim_eps)
    return torch.optim.Adam(params, lr=cfg.lr, betas=(cfg.adam_beta1, 0.999), eps=cfg.optim_eps)


def lr_at(cfg: RLConfig, frames: int) -> float:
    return cfg.lr * max(0.0, 1.0 - frames / max(cfg.frames, 1)) if cfg.lr_decay else cfg.lr


def write_config(setup: Setup, agent, algo_extra: dict | None = None) -> None:
    setup.run.write_json("config.json", {
        "config": to_dict(setup.cfg), "method": dataclasses.asdict(METHODS[setup.cfg.method]),
        "teacher": setup.teacher_info or None, "n_actions": setup.n_actions,
        "agent": agent.spec() if hasattr(agent, "spec") else None,
        "observations": setup.convert.spec() if hasattr(setup.convert, "spec") else None,
        "parameters": sum(p.numel() for p in agent.parameters()), "ldd_version": __version__,
        "torch": torch.__version__, "command": " ".join(sys.argv), **(algo_extra or {})})


class Tally:
    """Running sums between metric rows (plain floats, so a checkpoint can hold them)."""

    KEYS = ("episodes", "return", "wins", "length", "updates", "loss", "policy_loss", "baseline_loss",
            "entropy",
            "distill_loss", "shaping", "clip_fraction", "approx_kl", "learner_s", "actor_wait_s", "frames")

    def __init__(self, d: dict | None = None):
        self.d = dict.fromkeys(self.KEYS, 0.0)
        if d:
            self.d.update(d)

    def episodes(self, finished) -> None:
        for e in finished:
            self.d["episodes"] += 1
            self.d["return"] += e.ret
            self.d["wins"] += e.won
            self.d["length"] += e.length

    def losses(self, terms: dict[str, float]) -> None:
        self.d["updates"] += 1
        for k, v in terms.items():
            if k in self.d:
                self.d[k] += v

    def row(self, wall_s: float) -> dict[str, float]:
        d, n, u = self.d, max(self.d["episodes"], 1), max(self.d["updates"], 1)
        out = {k: d[k] / u for k in ("loss", "policy_loss", "baseline_loss", "entropy", "distill_loss",
                                     "shaping",
                                      "clip_fraction", "approx_kl")}
        if d["episodes"]:
            out.update({"return": d["return"] / n, "win_rate": d["wins"] / n, "length": d["length"] / n})
        out.update({"episodes": d["episodes"], "learner_s": d["learner_s"], "actor_wait_s": d["actor_wait_s"],
                    "frames_per_s": d["frames"] / wall_s if wall_s > 0 else 0.0})
        return out

    def reset(self) -> None:
        self.d = dict.fromkeys(self.KEYS, 0.0)
