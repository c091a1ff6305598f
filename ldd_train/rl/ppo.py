"""PPO (Schulman et al. 2017), as the paper trained Messenger: one process, a vector of
environments, rollouts of ``--unroll`` steps, GAE(lambda) advantages, then ``--ppo-epochs`` passes
of ``--ppo-minibatches`` minibatches of the clipped objective (+ value, entropy and
``alpha_d`` x distillation terms, means over steps: the CleanRL convention).

Reads top to bottom like ``impala.py``, and shares its unroll layout (``acting.py``): a minibatch
is a set of whole environment columns, replayed from the recurrent state the rollout started in,
so recurrent encoders train on the sequences they acted on. Deterministic for a seed; a resumed
run equals an uninterrupted one (each checkpoint starts new seeded episodes, as in IMPALA's
``--actors 0`` path).

Under ``torchrun`` each process steps its own environments (seeded by its rank) and the gradients
are averaged over the processes every minibatch (``gradient_step``); rank 0 writes the run.
"""
from __future__ import annotations

import time
from typing import Any

import torch

from ..objectives import (LossTerms, distillation_loss, entropy_loss, gae, ppo_policy_loss, ppo_value_loss,
                          shaped_reward)
from ..objectives.vtrace import action_log_probs
from .acting import (AgentActor, Unroller, buffer_specs, map_state, new_buffer, state_leaves,
                     transition_targets,
                     with_leaves)
from .config import RLConfig
from .envs import EnvVector
from .experiment import LoopState, RunLog, finish, gradient_step, lr_at, make_learner, prepare, write_config


def train(cfg: RLConfig, resume: bool = False, changed: set[str] | None = None) -> dict[str, Any]:
    setup = prepare(cfg, resume, changed)
    cfg = setup.cfg
    device = torch.device(cfg.device)
    T, E = cfg.unroll, cfg.envs_per_actor
    n_mb = max(1, min(cfg.ppo_minibatches, E))
    learner = make_learner(setup, device, acts_in_turn=True)
    agent, opt, acting, gen = learner.agent, learner.opt, learner.acting, learner.gen
    teacher, learner_teacher = learner.teacher, learner.learner_teacher   # None unless the method uses it
    state = LoopState.begin(setup, learner)
    write_config(setup, agent, {"algo": "ppo"})

    world = setup.world   # learner processes under torchrun: each steps its own E environments
    envs = EnvVector(cfg.env, E, cfg.train_split, cfg.env_args, cfg.seed, stream=1 + setup.rank)
    unroller = Unroller(AgentActor(acting, setup.convert, teacher, gen), envs, T)
    unroller.start(segment=state.updates)
    specs = buffer_specs(unroller.obs_t, setup.n_actions, acting.initial_state(E),
                         teacher.initial_state(E) if teacher is not None else None)
    buf = new_buffer(specs, T, E)
    obs_keys = list(unroller.obs_t)
    n_state = len(state_leaves(acting.initial_state(1)))
    n_tstate = len(state_leaves(teacher.initial_state(1))) if teacher is not None else 0

    log = RunLog(setup, state, f"ppo {cfg.env} {cfg.method}")
    try:
        while state.frames < cfg.frames:
            t0 = time.perf_counter()
            finished = unroller.unroll(buf)
            t1 = time.perf_counter()
            batch = {k: v.to(device) for k, v in buf.items()}
            obs = {k: batch[k] for k in obs_keys}
            term, trunc = batch["terminated"], batch["truncated"]
            done = term | trunc
            state0 = with_leaves(agent.initial_state(E, device),
                                 [batch[f"state/{i}"] for i in range(n_state)])
            actions = batch["action"][:-1]
            with torch.no_grad():  # the acting copy's values: these weights, these states
                old_values, bootstrap = batch["value"][:-1], batch["value"][-1]
                old_logp = action_log_probs(batch["logits"][:-1], actions)
                rewards, discounts = transition_targets(batch, cfg.gamma, cfg.reward_clip)
                t_rep, shaping = None, 0.0
                if teacher is not None:
                    tstate = with_leaves(teacher.initial_state(E, device),
                                         [batch[f"teacher_state/{i}"] for i in range(n_tstate)])
                    t_out = learner_teacher(obs, tstate, done)
                    t_rep = t_out.rep[:-1]
                    if cfg.shaping_beta > 0:
                        shaped = shaped_reward(rewards, t_out.prediction[:-1], obs[teacher.target][1:],
                                               cfg.shaping_beta, valid=~done[:-1])
                        shaping = float((rewards - shaped).mean())
                        rewards = shaped
                adv, returns = gae(rewards, old_values, bootstrap, discounts, cfg.gae_lambda)
            for g in opt.param_groups:
                g["lr"] = lr_at(cfg, state.frames)
            sums = dict.fromkeys(("loss", "policy_loss", "baseline_loss", "entropy", "distill_loss",
                                  "clip_fraction",
                                  "approx_kl"), 0.0)
            n_steps = 0
            for _ in range(cfg.ppo_epochs):
                perm = torch.randperm(E, generator=gen)
                for mb in perm.chunk(n_mb):
                    mb_d = mb.to(device)
                    mb_obs = {k: v.index_select(1, mb_d) for k, v in obs.items()}
                    mb_state = map_state(state0, lambda x, rows=mb_d: x.index_select(0, rows))
                    o = agent(mb_obs, mb_state, done.index_select(1, mb_d))
                    logits, values = o.logits[:-1], o.value[:-1]
                    a = adv.index_select(1, mb_d)
                    a = (a - a.mean()) / (a.std() + 1e-8) if a.numel() > 1 else a
                    pol = ppo_policy_loss(action_log_probs(logits, actions.index_select(1, mb_d)),
                                          old_logp.index_select(1, mb_d), a, cfg.ppo_clip)
                    distill = (distillation_loss(o.rep[:-1], t_rep.index_select(1, mb_d), cfg.distill_loss,
                                                 cfg.distill_steps)
                               if t_rep is not None and cfg.alpha_d > 0 else torch.zeros((), device=device))
                    terms = LossTerms(pol.loss, ppo_value_loss(values, None, returns.index_select(1, mb_d)),
                                      entropy_loss(logits), distill)
                    loss = terms.total(cfg.baseline_cost, cfg.entropy_cost, cfg.alpha_d)
                    gradient_step(opt, loss, agent.parameters(), cfg.grad_clip, world)
                    f = terms.as_floats()
                    for k, v in (("loss", float(loss.detach())), ("policy_loss", f["policy"]),
                                 ("baseline_loss", f["baseline"]), ("entropy", -f["entropy"]),
                                 ("distill_loss", f["distill"]), ("clip_fraction", float(pol.clip_fraction)),
                                 ("approx_kl", float(pol.approx_kl))):
                        sums[k] += v
                    n_steps += 1
            learner.push_weights()
            state.count(finished, {**{k: v / n_steps for k, v in sums.items()}, "shaping": shaping},
                        T * E * world, learner_s=time.perf_counter() - t1, actor_wait_s=t1 - t0)
            log.advance(T * E * world)
            log.row(state)
            log.evaluate(state, acting)
            if state.save_due(cfg):
                state.save(setup, learner, "ppo")
                unroller.start(segment=state.updates)
    finally:
        log.close()
        envs.close()
    return finish(setup, acting, state, log.last_eval)
