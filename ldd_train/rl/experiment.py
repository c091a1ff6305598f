"""What both learners share around their loops: the resolved config and run directory, the
teacher (its identity, its fit to the environment), the agent, the observation converter, the
optimiser, checkpoints and metric columns.

A learner reads: ``setup = prepare(cfg, resume, changed)``, ``learner = make_learner(setup, ...)``
(agent, optimiser, acting copy, teacher), ``state = LoopState.begin(setup, learner)`` (counters, restored
from the checkpoint on ``--resume``), ``log = RunLog(setup, state, ...)`` (train.csv, eval.csv, the
progress bar); its loop then calls ``log.row``, ``log.evaluate`` and ``state.save``, and ends with
``finish``. The algorithm itself stays in its own file.

Under ``torchrun`` (``Setup.rank`` / ``Setup.world``): rank 0's initial weights are broadcast,
``gradient_step(..., world)`` averages gradients, ``RunLog.row`` sums the tallies over the processes,
and only rank 0 writes config, metrics, evaluations, checkpoints and the exported policy.
"""
from __future__ import annotations

import dataclasses
import hashlib
import logging
import os
import sys
import copy
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from collections.abc import Callable

import torch
import torch.distributed as dist

from .. import __version__
from ..config import ConfigError, InputError, from_dict, to_dict
from ..runs import Metrics, RunDir, rng_state, set_rng_state
from .acting import AgentActor
from .config import RLConfig
from .envs import episode_seed, make_env
from .evaluation import EVAL_COLUMNS, evaluate
from .export import export_policy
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
        raise InputError(f"--teacher {path}: no teacher file there (expected a pretraining run "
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
    rank: int = 0                            # this learner process under torchrun (0 alone writes the run)
    world: int = 1                           # learner processes

    def new_agent(self):
        return self.agent_factory()


def distributed(device: str) -> tuple[int, int]:
    """(rank, world size), starting the process group when launched by torchrun (gloo for CPU learners,
    nccl for GPU ones, each on its local GPU)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        cuda = device.startswith("cuda")
        if cuda and device == "cuda":
            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
        dist.init_process_group("nccl" if cuda else "gloo")
    return (dist.get_rank(), dist.get_world_size()) if world > 1 else (0, 1)


def all_reduce_mean(tensors: list[torch.Tensor], world: int) -> None:
    """Average ``tensors`` in place over the learner processes (one flat all-reduce)."""
    if world == 1 or not tensors:
        return
    flat = torch.cat([t.reshape(-1) for t in tensors])
    dist.all_reduce(flat)
    flat /= world
    for t, v in zip(tensors, flat.split([t.numel() for t in tensors])):
        t.copy_(v.view_as(t))


def resolve_config(cfg: RLConfig, changed: set[str], resume: bool) -> tuple[RLConfig, RunDir, int | None]:
    out = cfg.out or f"runs/rl-{cfg.env}-{cfg.method}-s{cfg.seed}"
    cfg = dataclasses.replace(cfg, out=out)
    run = RunDir(out)
    step = run.resume_step(resume)
    if resume and (run.path / "config.json").exists():
        saved = from_dict(RLConfig, run.read_json("config.json")["config"])
        fresh = resolve_method(dataclasses.replace(cfg, **{k: getattr(saved, k) for k in ("env", "method")
                                                            if k not in changed}))
        clash = {k: (getattr(saved, k), getattr(fresh, k)) for k in changed - RESUMABLE_CHANGES - {"out"}
                 if getattr(saved, k) != getattr(fresh, k)}
        if clash:
            raise ConfigError(f"--resume: these settings differ from the saved run {out}: "
                             + ", ".join(f"{k} (saved {a!r}, now {b!r})" for k,
                                         (a, b) in sorted(clash.items())))
        cfg = dataclasses.replace(saved, **{k: getattr(cfg, k) for k in changed & RESUMABLE_CHANGES})
    else:
        cfg = resolve_method(cfg)
    return cfg, run, step if resume else None


def prepare(cfg: RLConfig, resume: bool = False, changed: set[str] | None = None) -> Setup:
    if not cfg.env and not resume:
        raise ConfigError("--env is required (an ldd_envs id)")
    cfg, run, start = resolve_config(cfg, set(changed or ()), resume)
    rank, world = distributed(cfg.device)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    try:
        probe = make_env(cfg.env, cfg.train_split, cfg.env_args)
    except KeyError as e:   # an unknown id: the message lists the known ones
        raise ConfigError(f"--env: {e.args[0]}") from None
    n_actions = int(probe.action_space.n)
    setup = Setup(cfg, run, start, n_actions, rank=rank, world=world)
    if needs_teacher(cfg) and not cfg.teacher:
        m = METHODS[cfg.method]
        raise ConfigError(f"--method {cfg.method} ({m.paper}) needs --teacher RUN_DIR_OR_teacher.pt "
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
    from ..models.agent_file import init_agent, load_init
    from . import observations
    cfg = setup.cfg
    obs, _ = probe.reset(seed=0)
    init = None if cfg.init in ("teacher", "none") else load_init(cfg.init, setup.n_actions)  # --init PATH
    if cfg.model_size and (setup.teacher_model is not None or init is not None):
        raise ConfigError(f"--model-size {cfg.model_size}: the agent takes the size of its teacher or --init "
                          f"file; leave --model-size out")
    if cfg.model and (setup.teacher_model is not None or init is not None):
        given = setup.teacher_model if setup.teacher_model is not None else \
            (init.agent if init.agent is not None else init.teacher)
        if getattr(given, "encoder_name", cfg.model) != cfg.model:
            raise ConfigError(f"--model {cfg.model}: the agent takes the encoder of its teacher or --init "
                              f"file ({given.encoder_name}); leave --model out")
    shaped = setup.teacher_model if setup.teacher_model is not None or init is None else \
        (init.agent if init.agent is not None else init.teacher)
    # an agent file's policy is made: it decides whether commands are scored (no rows for a slot head);
    # a teacher file gives an encoder only, so the scorer is added as for --teacher --init teacher
    scorer = cfg.command_scorer if init is None or init.agent is None else \
        observations.agent_command_scorer(init.agent, cfg.command_scorer)
    conv = observations.for_agent(probe, obs, teacher=shaped,
                                  vocabs=setup.teacher_extra.get("vocabs") if setup.teacher_model is not None
                                  else (init.vocabs if init is not None else None),
                                  text_len=cfg.text_len or 32, episode_text_len=cfg.episode_text_len or 128,
                                  encoder=cfg.model or None, seed=cfg.seed, vocab_episodes=cfg.vocab_episodes,
                                  command_scorer=scorer, command_len=cfg.command_len)
    setup.convert = conv
    teacher, n = setup.teacher_model, setup.n_actions

    def factory():
        torch.manual_seed(cfg.seed)
        if init is not None:
            return init_agent(init, conv.fields, n, settings=conv.encoder_settings)
        if teacher is not None:
            return Agent.from_teacher(teacher, n, init=cfg.init == "teacher", settings=conv.encoder_settings)
        settings = {**({"size": cfg.model_size} if cfg.model_size else {}), **conv.encoder_settings,
                    **cfg.model_args}
        return Agent.for_fields(conv.fields, n, encoder=cfg.model or None, settings=settings)
    setup.agent_factory = factory


def make_optimizer(cfg: RLConfig, params) -> torch.optim.Optimizer:
    if cfg.optimizer == "rmsprop":
        return torch.optim.RMSprop(params, lr=cfg.lr, alpha=cfg.rmsprop_alpha, eps=cfg.optim_eps)
    return torch.optim.Adam(params, lr=cfg.lr, betas=(cfg.adam_beta1, 0.999), eps=cfg.optim_eps)


def gradient_step(opt: torch.optim.Optimizer, loss: torch.Tensor, params, grad_clip: float, world: int = 1
                  ) -> None:
    """Backward, (under torchrun) average the gradients over the learner processes, clip their global
    norm (when ``grad_clip > 0``), one optimiser step."""
    params = list(params)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    all_reduce_mean([p.grad for p in params if p.grad is not None], world)
    if grad_clip:
        torch.nn.utils.clip_grad_norm_(params, grad_clip)
    opt.step()


def lr_at(cfg: RLConfig, frames: int) -> float:
    return cfg.lr * max(0.0, 1.0 - frames / max(cfg.frames, 1)) if cfg.lr_decay else cfg.lr


def write_config(setup: Setup, agent, algo_extra: dict | None = None) -> None:
    if setup.rank != 0:
        return
    setup.run.write_json("config.json", {
        "config": to_dict(setup.cfg), "method": dataclasses.asdict(METHODS[setup.cfg.method]),
        "teacher": setup.teacher_info or None, "n_actions": setup.n_actions,
        "agent": agent.spec() if hasattr(agent, "spec") else None,
        "observations": setup.convert.spec() if hasattr(setup.convert, "spec") else None,
        "parameters": sum(p.numel() for p in agent.parameters()), "ldd_version": __version__,
        "torch": torch.__version__, "command": " ".join(sys.argv), "world_size": setup.world,
        **(algo_extra or {})})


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


# --------------------------------------------------------------------------- what both loops hold
@dataclass
class Learner:
    agent: Any                        # the agent that learns, on cfg.device
    opt: torch.optim.Optimizer
    acting: Any                       # the CPU agent that acts: ``agent`` itself when it may be
    teacher: Any                      # the frozen teacher on the CPU when the method uses it, else None
    learner_teacher: Any              # the same on cfg.device
    gen: torch.Generator              # the acting (and minibatch) generator

    def push_weights(self) -> None:
        """The learner's weights to the acting copy (nothing to do when they are one agent)."""
        if self.acting is not self.agent:
            with torch.no_grad():
                for p, q in zip(self.acting.parameters(), self.agent.parameters()):
                    p.copy_(q.detach().to("cpu"))


def make_learner(setup: Setup, device: torch.device, acts_in_turn: bool) -> Learner:
    """``acts_in_turn``: acting and learning alternate in this process, so on the CPU one agent does both."""
    cfg = setup.cfg
    agent = setup.new_agent().to(device)
    opt = make_optimizer(cfg, agent.parameters())
    acting = agent if (acts_in_turn and device.type == "cpu") else copy.deepcopy(agent).to("cpu")
    uses = setup.teacher is not None and (cfg.alpha_d > 0 or cfg.shaping_beta > 0)
    teacher = setup.teacher if uses else None
    learner_teacher = copy.deepcopy(teacher).to(device) if uses and device.type != "cpu" else teacher
    # each learner process samples its own actions and minibatches (as IMPALA's actors do)
    gen = torch.Generator().manual_seed(episode_seed(cfg.seed, 1 + setup.rank, 0xAC7))
    learner = Learner(agent, opt, acting, teacher, learner_teacher, gen)
    if setup.world > 1:  # one set of initial weights: rank 0's
        for t in list(agent.parameters()) + list(agent.buffers()):
            dist.broadcast(t.data, 0)
        learner.push_weights()
    return learner


@dataclass
class LoopState:
    """The loop's counters; with the learner's weights, optimiser and RNGs, all a checkpoint holds."""
    frames: int = 0
    updates: int = 0
    next_eval: int | None = None
    tally: Tally = field(default_factory=Tally)

    @classmethod
    def begin(cls, setup: Setup, learner: Learner) -> LoopState:
        """Fresh counters, or (``--resume``) the checkpoint's, with the learner restored from it too."""
        state = cls(next_eval=setup.cfg.eval_every or None)
        if setup.start is not None:
            ck = setup.run.load(setup.start)
            written = ck.get("world_size", 1)
            if written != setup.world:
                raise ConfigError(f"{setup.run.path}: checkpoint {setup.start} was written by {written} "
                                 f"learner processes; resume it with the same number (this run has "
                                 f"{setup.world})")
            mine = ck["ranks"][setup.rank] if setup.world > 1 else ck
            try:
                learner.agent.load_state_dict(ck["model"])
            except RuntimeError as e:   # e.g. a run saved when this code built another policy head
                want, got = set(learner.agent.state_dict()), set(ck["model"])
                why = (f"missing {sorted(want - got)[:4]}, unexpected {sorted(got - want)[:4]}" if want != got
                       else " ".join(str(e).split())[:300])
                raise ConfigError(f"{setup.run.path}: checkpoint {setup.start} does not fit the agent this "
                                  f"code builds for its config ({why}); start it afresh") from None
            learner.opt.load_state_dict(ck["optimizer"])
            learner.gen.set_state(mine["generator"])
            set_rng_state(mine["rng"])
            state = cls(ck["frames"], ck["updates"], ck["next_eval"], Tally(mine["tally"]))
            if learner.acting is not learner.agent:
                learner.acting.load_state_dict(learner.agent.state_dict())
        return state

    def count(self, finished, terms: dict[str, float], frames: int, learner_s: float, actor_wait_s: float
              ) -> None:
        """One update done: its frames, finished episodes, loss terms and timings."""
        self.updates += 1
        self.frames += frames
        self.tally.episodes(finished)
        self.tally.losses(terms)
        self.tally.d["frames"] += frames
        self.tally.d["learner_s"] += learner_s
        self.tally.d["actor_wait_s"] += actor_wait_s

    def save_due(self, cfg: RLConfig) -> bool:
        every = bool(cfg.checkpoint_every and self.updates % cfg.checkpoint_every == 0)
        return every or self.frames >= cfg.frames

    def save(self, setup: Setup, learner: Learner, algo: str) -> None:
        """Rank 0 writes the checkpoint; under torchrun it holds every process's RNGs and tally too."""
        mine = {"generator": learner.gen.get_state(), "rng": rng_state(), "tally": dict(self.tally.d)}
        ranks = [mine]
        if setup.world > 1:
            ranks = [None] * setup.world
            dist.all_gather_object(ranks, mine)
        if setup.rank == 0:
            extra = {"ranks": ranks, "world_size": setup.world} if setup.world > 1 else {}
            setup.run.save(self.updates, {"version": 1, "updates": self.updates, "frames": self.frames,
                                          "next_eval": self.next_eval, "model": learner.agent.state_dict(),
                                          "optimizer": learner.opt.state_dict(), **mine, "algo": algo,
                                          **extra}, keep=setup.cfg.keep_checkpoints)
        if setup.world > 1:
            dist.barrier()


class RunLog:
    """train.csv (and TensorBoard), eval.csv and the progress bar of one run."""

    def __init__(self, setup: Setup, state: LoopState, desc: str):
        self.setup, self.cfg = setup, setup.cfg
        self.writes = setup.rank == 0   # under torchrun the other processes write nothing
        self.metrics = self.evals = self.bar = None
        if self.writes:
            self.metrics = Metrics(setup.run, TRAIN_COLUMNS, resume_step=setup.start)
            self.evals = Metrics(setup.run, EVAL_COLUMNS, resume_step=setup.start, tensorboard=False,
                                 file="eval.csv")
        if self.cfg.progress and self.writes:
            from tqdm import tqdm
            self.bar = tqdm(total=self.cfg.frames, initial=state.frames, desc=desc, unit="frame",
                            dynamic_ncols=True)
        self.t_start = self.t_row = time.perf_counter()
        self.last_eval: dict = {}

    def advance(self, frames: int) -> None:
        if self.bar is not None:
            self.bar.update(frames)

    def row(self, state: LoopState, extra: dict | None = None) -> None:
        """A train row every ``--log-every`` updates and at the end (then the tally starts again)."""
        cfg = self.cfg
        if not (state.updates % cfg.log_every == 0 or state.frames >= cfg.frames):
            return
        now = time.perf_counter()
        tally = reduce_tally(state.tally, self.setup.world)
        wall_s, self.t_row = now - self.t_row, now
        state.tally.reset()
        if not self.writes:
            return
        row = tally.row(wall_s)
        self.metrics.log(state.updates, "train", {**row, "frames": state.frames, "updates": state.updates,
                                                  **(extra or {}), "lr": lr_at(cfg, state.frames),
                                                  "elapsed_s": now - self.t_start})
        if self.bar is not None and "win_rate" in row:
            self.bar.set_postfix(ret=f"{row['return']:.2f}", win=f"{row['win_rate']:.2f}")

    def evaluate(self, state: LoopState, acting) -> None:
        """A held-out evaluation every ``--eval-every`` frames and at the end."""
        cfg = self.cfg
        due = state.next_eval is not None and state.frames >= state.next_eval
        if not (due or state.frames >= cfg.frames):
            return
        if self.writes:
            self.last_eval = run_eval(self.setup, acting, self.evals, self.metrics, state.frames,
                                      state.updates)
        while state.next_eval is not None and state.next_eval <= state.frames:
            state.next_eval += cfg.eval_every

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        if self.writes:
            self.metrics.close()
            self.evals.close()


def reduce_tally(tally: Tally, world: int) -> Tally:
    """The tally over all learner processes: episodes, losses and updates summed (so the row's means are
    over every process), frames and timings as their mean (each process counts every process's frames)."""
    if world == 1:
        return Tally(tally.d)
    keys = list(Tally.KEYS)
    t = torch.tensor([tally.d[k] for k in keys], dtype=torch.float64)
    dist.all_reduce(t)
    d = dict(zip(keys, t.tolist()))
    for k in ("frames", "learner_s", "actor_wait_s"):
        d[k] /= world
    return Tally(d)


def run_eval(setup: Setup, acting, evals: Metrics, metrics: Metrics, frames: int, updates: int) -> dict:
    """Held-out evaluation with its own generator (it never moves the training RNG)."""
    cfg = setup.cfg
    if cfg.eval_episodes <= 0:
        return {}
    was = acting.training
    acting.eval()
    chooser = AgentActor(acting, setup.convert, None, torch.Generator().manual_seed(cfg.seed + 7919))
    res = evaluate(chooser, cfg.env, cfg.eval_split, cfg.eval_episodes, seed=cfg.seed, n_envs=cfg.eval_envs,
                   env_args=cfg.env_args)
    acting.train(was)
    for mode, r in res.items():
        evals.log(updates, mode, {"frames": frames, **r})  # split column: greedy | sampled
        if metrics.tb is not None:
            for k in ("win_rate", "mean_return", "mean_length"):
                metrics.tb.add_scalar(f"eval_{mode}/{k}", r[k], frames)
    return res


def weights_sha256(state: dict[str, torch.Tensor]) -> str:
    """A digest of a state dict (names, dtypes, shapes, values): equal digests, equal weights."""
    h = hashlib.sha256()
    for k, t in state.items():
        t = t.detach().cpu().contiguous()
        h.update(f"{k}:{t.dtype}:{tuple(t.shape)}".encode())
        h.update(t.view(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def finish(setup: Setup, acting, state: LoopState, last_eval: dict) -> dict[str, Any]:
    """The end of a run: policy.pt2 (with ``--export``) and result.json, written by rank 0 alone."""
    cfg, run = setup.cfg, setup.run
    result = {"run": str(run.path), "frames": state.frames, "updates": state.updates, "eval": last_eval,
              "policy": str(run.path / "policy.pt2") if cfg.export else None, "rank": setup.rank,
              "world_size": setup.world, "weights_sha256": weights_sha256(acting.state_dict())}
    if setup.rank == 0:
        if cfg.export:
            export_policy(acting, setup, run.path / "policy.pt2")
        run.write_json("result.json", result)
    if setup.world > 1:
        dist.barrier()
    return result
