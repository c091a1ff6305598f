"""IMPALA (Espeholt et al. 2018): actors act, a learner learns from their unrolls with V-trace.

Reads top to bottom: set up (config, teacher, agent, optimiser, run directory), start the actors,
then the loop: take ``B`` unrolls -> replay them through the agent (and the frozen teacher) from
the recurrent states they started in -> V-trace targets -> policy-gradient + baseline + entropy
(+ ``alpha_d`` x distillation) -> optimiser step, gradient clip -> weights back to the actors; with
metrics, held-out evaluations and checkpoints on the way, and ``policy.pt2`` at the end.

Actors (``--actors N``): forked processes, one thread each, each stepping ``--envs-per-actor``
environments with batched inference on a CPU copy of the agent that shares memory with the
learner's copy, writing ``T + 1``-step unrolls (``acting.py``) into shared-memory buffers handed out
by a free and a full queue (the monobeast design). An actor watches its parent and exits when the
learner is gone; an actor that fails sends its traceback and the learner stops the run with it.

Under ``torchrun`` (several learner processes, e.g. one per GPU): each process runs its own actors
(seed streams distinct over all processes) and learns from its own batch; the gradients are averaged
over the processes every step (``gradient_step``), rank 0's initial weights are broadcast, so every
process holds the same weights; rank 0 alone writes the run.

``--actors 0``: one vector of environments acts and the learner learns in turn, in this process:
deterministic for a seed, and a resumed run equals an uninterrupted one (at every checkpoint all
environments start new episodes with seeds named by the update count, so nothing but the
checkpoint is needed to continue; the cut episodes count as truncated).

Loss reduction: sums over the unroll's steps, TorchBeast's convention, which the learning rates of
the paper's table assume; the distillation term is a per-step mean times the number of steps it
covers, so ``alpha_d`` weighs one step's distance against one step's policy loss.
"""
from __future__ import annotations

import logging
import os
import queue
import time
import traceback
from typing import Any

import torch
import torch.multiprocessing as mp

from ..objectives import (LossTerms, baseline_loss, distillation_loss, entropy_loss, policy_gradient_loss,
                          shaped_reward, vtrace)
from ..config import ConfigError
from .acting import (AgentActor, Unroller, buffer_specs, new_buffer, state_leaves, transition_targets,
                     with_leaves)
from .config import RLConfig
from .envs import EnvVector, episode_seed
from .experiment import (LoopState, RunLog, Setup, finish, gradient_step, lr_at, make_learner, prepare,
                         write_config)

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------- the learner step
def learn(agent, teacher, opt, batch: dict[str, torch.Tensor], cfg: RLConfig, obs_keys: list[str],
          n_state: int, n_tstate: int, device, world: int = 1) -> dict[str, float]:
    """One optimiser step on a batch of unrolls ([T + 1, B, ...], see ``acting.py``); under torchrun
    (``world`` learner processes) the gradients are averaged over the processes before the step."""
    batch = {k: v.to(device, non_blocking=True) for k, v in batch.items()}
    B = batch["reward"].shape[1]
    obs = {k: batch[k] for k in obs_keys}
    term, trunc = batch["terminated"], batch["truncated"]
    done = term | trunc
    state = with_leaves(agent.initial_state(B, device), [batch[f"state/{i}"] for i in range(n_state)])
    out = agent(obs, state, done)
    logits, values, bootstrap = out.logits[:-1], out.value[:-1], out.value[-1]
    actions = batch["action"][:-1]
    rewards, discounts = transition_targets(batch, cfg.gamma, cfg.reward_clip)
    distill = torch.zeros((), device=device)
    shaping = 0.0
    if teacher is not None and (cfg.alpha_d > 0 or cfg.shaping_beta > 0):
        tstate = with_leaves(teacher.initial_state(B, device),
                             [batch[f"teacher_state/{i}"] for i in range(n_tstate)])
        t_out = teacher(obs, tstate, done)
        if cfg.shaping_beta > 0:
            shaped = shaped_reward(rewards, t_out.prediction[:-1], obs[teacher.target][1:], cfg.shaping_beta,
                                   valid=~done[:-1])
            shaping = float((rewards - shaped).mean())
            rewards = shaped
        if cfg.alpha_d > 0:
            steps = (logits.shape[0] if cfg.distill_steps == "all" else 1) * B
            distill = distillation_loss(out.rep[:-1], t_out.rep[:-1], cfg.distill_loss,
                                        cfg.distill_steps) * steps
    vt = vtrace.from_logits(batch["logits"][:-1], logits, actions, discounts, rewards, values, bootstrap)
    terms = LossTerms(policy_gradient_loss(logits, actions, vt.pg_advantages, reduction="sum"),
                      baseline_loss(values, vt.vs,
                                    reduction="sum"), entropy_loss(logits, reduction="sum"), distill)
    loss = terms.total(cfg.baseline_cost, cfg.entropy_cost, cfg.alpha_d)
    gradient_step(opt, loss, agent.parameters(), cfg.grad_clip, world)
    f = terms.as_floats()
    return {"loss": float(loss.detach()), "policy_loss": f["policy"], "baseline_loss": f["baseline"],
            "entropy": -f["entropy"] / max(logits.shape[0] * B,
                                           1), "distill_loss": f["distill"], "shaping": shaping}


# --------------------------------------------------------------------------- actor processes
def actor_stream(setup: Setup, idx: int) -> int:
    """The seed stream of actor ``idx`` of this learner process: distinct over every process's actors
    (rank 0's are those of a run without torchrun)."""
    return 1 + setup.rank * max(setup.cfg.actors, 1) + idx


def _actor(idx: int, setup: Setup, model, teacher, T: int, buffers: list, free_q, full_q, err_q,
           parent: int) -> None:
    try:
        torch.set_num_threads(1)
        cfg = setup.cfg
        stream = actor_stream(setup, idx)
        gen = torch.Generator().manual_seed(episode_seed(cfg.seed, stream, 0xAC7))
        envs = EnvVector(cfg.env, cfg.envs_per_actor, cfg.train_split, cfg.env_args, cfg.seed, stream=stream)
        unroller = Unroller(AgentActor(model, setup.convert, teacher, gen), envs, T)
        unroller.start(segment=setup.start or 0)
        while os.getppid() == parent:
            try:
                b = free_q.get(timeout=1.0)
            except queue.Empty:
                continue
            if b is None:
                break
            t0 = time.perf_counter()
            finished = unroller.unroll(buffers[b])
            full_q.put((b, [(e.ret, e.length, e.won, e.truncated) for e in finished],
                        time.perf_counter() - t0))
    except KeyboardInterrupt:
        pass
    except BaseException:  # noqa: BLE001  (the learner ends the run with this traceback)
        err_q.put((idx, traceback.format_exc()))


class ActorError(RuntimeError):
    """An actor process failed or died; the message holds its traceback."""


class _Finished:
    def __init__(self, ret, length, won, truncated):
        self.ret, self.length, self.won, self.truncated = ret, length, won, truncated


class ActorPool:
    """The actor processes and their buffers; ``get(n)`` returns n full buffers' indices."""

    def __init__(self, setup: Setup, model, teacher, specs: dict, T: int):
        cfg = setup.cfg
        self.ctx = mp.get_context("fork")
        n_buffers = max(2 * cfg.actors, cfg.batch_size // cfg.envs_per_actor + cfg.actors)
        self.buffers = [new_buffer(specs, T, cfg.envs_per_actor, shared=True) for _ in range(n_buffers)]
        self.free_q, self.full_q, self.err_q = self.ctx.Queue(), self.ctx.Queue(), self.ctx.Queue()
        for b in range(n_buffers):
            self.free_q.put(b)
        self.procs = []
        for i in range(cfg.actors):
            p = self.ctx.Process(target=_actor, args=(i, setup, model, teacher, T, self.buffers, self.free_q,
                                                       self.full_q, self.err_q, os.getpid()), daemon=True)
            p.start()
            self.procs.append(p)

    def _check(self) -> None:
        try:
            idx, tb = self.err_q.get_nowait()
        except queue.Empty:
            dead = [i for i, p in enumerate(self.procs) if not p.is_alive()]
            if dead:
                raise ActorError(f"actor {dead[0]} died (exit code {self.procs[dead[0]].exitcode}) without "
                                   f"an error message") from None
            return
        raise ActorError(f"actor {idx} failed:\n{tb.rstrip()}")

    def get(self, n: int) -> list[tuple[int, list, float]]:
        got = []
        while len(got) < n:
            try:
                got.append(self.full_q.get(timeout=1.0))
            except queue.Empty:
                self._check()
        return got

    def release(self, indices) -> None:
        for b in indices:
            self.free_q.put(b)

    def close(self) -> None:
        for _ in self.procs:
            self.free_q.put(None)
        for p in self.procs:
            p.join(timeout=5)
            if p.is_alive():
                p.kill()


def stack(buffers: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Unrolls [T + 1, E, ...] side by side: [T + 1, sum E, ...] (states [sum E, ...])."""
    if len(buffers) == 1:
        return {k: v.clone() for k, v in buffers[0].items()}
    out = {}
    for k in buffers[0]:
        dim = 0 if k.startswith(("state/", "teacher_state/")) else 1
        out[k] = torch.cat([b[k] for b in buffers], dim)
    return out


# --------------------------------------------------------------------------- the loop
def train(cfg: RLConfig, resume: bool = False, changed: set[str] | None = None) -> dict[str, Any]:
    setup = prepare(cfg, resume, changed)
    cfg = setup.cfg
    device = torch.device(cfg.device)
    T, E = cfg.unroll, cfg.envs_per_actor
    sync = cfg.actors == 0
    B = E if sync else (cfg.batch_size or E)
    if B % E:
        raise ConfigError(f"--batch-size {B} is not a multiple of --envs-per-actor {E}")
    learner = make_learner(setup, device, acts_in_turn=sync)
    agent, opt, acting = learner.agent, learner.opt, learner.acting
    teacher, learner_teacher = learner.teacher, learner.learner_teacher   # None unless the method uses it
    state = LoopState.begin(setup, learner)
    write_config(setup, agent, {"algo": "impala", "batch": B, "synchronous": sync})

    probe_env = EnvVector(cfg.env, 1, cfg.train_split, cfg.env_args, cfg.seed, stream=0)
    probe_obs = setup.convert(probe_env.reset(0))
    specs = buffer_specs(probe_obs, setup.n_actions, acting.initial_state(E),
                         teacher.initial_state(E) if teacher is not None else None)
    probe_env.close()
    obs_keys = list(probe_obs)
    n_state = len(state_leaves(acting.initial_state(1)))
    n_tstate = len(state_leaves(teacher.initial_state(1))) if teacher is not None else 0

    pool = unroller = buf = None
    if sync:
        envs = EnvVector(cfg.env, E, cfg.train_split, cfg.env_args, cfg.seed, stream=actor_stream(setup, 0))
        unroller = Unroller(AgentActor(acting, setup.convert, teacher, learner.gen), envs, T)
        unroller.start(segment=state.updates)
        buf = new_buffer(specs, T, E)
    else:
        acting.share_memory()
        pool = ActorPool(setup, acting, teacher, specs, T)

    # after the fork: the actors inherit no TensorBoard writer thread
    log = RunLog(setup, state, f"rl {cfg.env} {cfg.method}")
    try:
        while state.frames < cfg.frames:
            t0 = time.perf_counter()
            if sync:
                finished = unroller.unroll(buf)
                batch = buf
                t_act = time.perf_counter() - t0
            else:
                got = pool.get(B // E)
                batch = stack([pool.buffers[b] for b, _, _ in got])
                pool.release([b for b, _, _ in got])
                finished = [_Finished(*e) for _, eps, _ in got for e in eps]
                t_act = time.perf_counter() - t0
            t1 = time.perf_counter()
            for g in opt.param_groups:
                g["lr"] = lr_at(cfg, state.frames)
            terms = learn(agent, learner_teacher, opt, batch, cfg, obs_keys, n_state, n_tstate, device,
                          setup.world)
            learner.push_weights()
            # frames over every learner process (each learns from its own actors' B unrolls)
            state.count(finished, terms, T * B * setup.world, learner_s=time.perf_counter() - t1,
                        actor_wait_s=t_act)
            log.advance(T * B * setup.world)
            log.row(state, {"episodes_total": state.tally.d["episodes"]})
            log.evaluate(state, acting)
            if state.save_due(cfg):
                state.save(setup, learner, "impala")
                if sync:  # the next segment: new seeded episodes, so the checkpoint alone continues the run
                    unroller.start(segment=state.updates)
    finally:
        if pool is not None:
            pool.close()
        log.close()
    return finish(setup, acting, state, log.last_eval)

