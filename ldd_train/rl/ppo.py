"""PPO (Schulman et al. 2017), as the paper trained Messenger: one process, a vector of
environments, rollouts of ``--unroll`` steps, GAE(lambda) advantages, then ``--ppo-epochs`` passes
of ``--ppo-minibatches`` minibatches of the clipped objective (+ value, entropy and
``alpha_d`` x distillation terms, means over steps: the CleanRL convention).

Reads top to bottom like ``impala.py``, and shares its unroll layout (``acting.py``): a minibatch
is a set of whole environment columns, replayed from the recurrent state the rollout started in,
so recurrent encoders train on the sequences they acted on. Deterministic for a seed; a resumed
run equals an uninterrupted one (each checkpoint starts new seeded episodes, as in IMPALA's
``--actors 0`` path).
"""
from __future__ import annotations

import copy
import time
from typing import Any

import torch

from ..objectives import (LossTerms, distillation_loss, entropy_loss, gae, ppo_policy_loss, ppo_value_loss,
                          shaped_reward)
from ..objectives.vtrace import action_log_probs
from ..runs import Metrics, rng_state, set_rng_state
from .acting import (AgentActor, Unroller, buffer_specs, map_state, new_buffer, state_leaves,
                     transition_targets,
                     with_leaves)
from .config import RLConfig
from .envs import EnvVector, episode_seed
from .evaluation import EVAL_COLUMNS
from .experiment import TRAIN_COLUMNS, Tally, lr_at, make_optimizer, prepare, write_config
from .export import export_policy
from .impala import run_eval


def train(cfg: RLConfig, resume: bool = False, changed: set[str] | None = None) -> dict[str, Any]:
    setup = prepare(cfg, resume, changed)
    cfg, run = setup.cfg, setup.run
    device = torch.device(cfg.device)
    T, E = cfg.unroll, cfg.envs_per_actor
    n_mb = max(1, min(cfg.ppo_minibatches, E))
    agent = setup.new_agent().to(device)
    opt = make_optimizer(cfg, agent.parameters())
    acting = agent if device.type == "cpu" else copy.deepcopy(agent).to("cpu")
    teacher = setup.teacher
    use_teacher = teacher is not None and (cfg.alpha_d > 0 or cfg.shaping_beta > 0)
    learner_teacher = (copy.deepcopy(teacher).to(device) if use_teacher and device.type != "cpu" else teacher)
    gen = torch.Generator().manual_seed(episode_seed(cfg.seed, 1, 0xAC7))

    frames = updates = 0
    next_eval = cfg.eval_every or None
    tally = Tally()
    if setup.start is not None:
        ck = run.load(setup.start)
        agent.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        gen.set_state(ck["generator"])
        set_rng_state(ck["rng"])
        frames, updates, next_eval = ck["frames"], ck["updates"], ck["next_eval"]
        tally = Tally(ck["tally"])
        if acting is not agent:
            acting.load_state_dict(agent.state_dict())
    write_config(setup, agent, {"algo": "ppo"})
    metrics = Metrics(run, TRAIN_COLUMNS, resume_step=setup.start)
    evals = Metrics(run, EVAL_COLUMNS, resume_step=setup.start, tensorboard=False, file="eval.csv")

    envs = EnvVector(cfg.env, E, cfg.train_split, cfg.env_args, cfg.seed, stream=1)
    unroller = Unroller(AgentActor(acting, setup.convert, teacher if use_teacher else None, gen), envs, T)
    unroller.start(segment=updates)
    specs = buffer_specs(unroller.obs_t, setup.n_actions, acting.initial_state(E),
                         teacher.initial_state(E) if use_teacher else None)
    buf = new_buffer(specs, T, E)
    obs_keys = list(unroller.obs_t)
    n_state = len(state_leaves(acting.initial_state(1)))
    n_tstate = len(state_leaves(teacher.initial_state(1))) if use_teacher else 0

    bar = None
    if cfg.progress:
        from tqdm import tqdm
        bar = tqdm(total=cfg.frames, initial=frames, desc=f"ppo {cfg.env} {cfg.method}", unit="frame",
                   dynamic_ncols=True)
    t_start = t_row = time.perf_counter()
    last_eval: dict = {}
    try:
        while frames < cfg.frames:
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
                if use_teacher:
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
                g["lr"] = lr_at(cfg, frames)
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
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    if cfg.grad_clip:
                        torch.nn.utils.clip_grad_norm_(agent.parameters(), cfg.grad_clip)
                    opt.step()
                    f = terms.as_floats()
                    for k, v in (("loss", float(loss.detach())), ("policy_loss", f["policy"]),
                                 ("baseline_loss", f["baseline"]), ("entropy", -f["entropy"]),
                                 ("distill_loss", f["distill"]), ("clip_fraction", float(pol.clip_fraction)),
                                 ("approx_kl", float(pol.approx_kl))):
                        sums[k] += v
                    n_steps += 1
            if acting is not agent:
                with torch.no_grad():
                    for p, q in zip(acting.parameters(), agent.parameters()):
                        p.copy_(q.detach().to("cpu"))
            updates += 1
            frames += T * E
            tally.episodes(finished)
            tally.losses({**{k: v / n_steps for k, v in sums.items()}, "shaping": shaping})
            tally.d["frames"] += T * E
            tally.d["learner_s"] += time.perf_counter() - t1
            tally.d["actor_wait_s"] += t1 - t0
            if bar is not None:
                bar.update(T * E)
            if updates % cfg.log_every == 0 or frames >= cfg.frames:
                now = time.perf_counter()
                row = tally.row(now - t_row)
                metrics.log(updates, "train", {**row, "frames": frames, "updates": updates,
                                               "lr": lr_at(cfg, frames),
                                               "elapsed_s": now - t_start})
                if bar is not None and "win_rate" in row:
                    bar.set_postfix(ret=f"{row['return']:.2f}", win=f"{row['win_rate']:.2f}")
                tally.reset()
                t_row = now
            if next_eval is not None and frames >= next_eval or frames >= cfg.frames:
                last_eval = run_eval(setup, acting, evals, metrics, frames, updates)
                while next_eval is not None and next_eval <= frames:
                    next_eval += cfg.eval_every
            if (cfg.checkpoint_every and updates % cfg.checkpoint_every == 0) or frames >= cfg.frames:
                run.save(updates, {"version": 1, "updates": updates, "frames": frames, "next_eval": next_eval,
                                   "model": agent.state_dict(), "optimizer": opt.state_dict(),
                                   "generator": gen.get_state(), "rng": rng_state(), "tally": dict(tally.d),
                                   "algo": "ppo"}, keep=cfg.keep_checkpoints)
                unroller.start(segment=updates)
    finally:
        if bar is not None:
            bar.close()
        metrics.close()
        evals.close()
        envs.close()
    if cfg.export:
        export_policy(acting, setup, run.path / "policy.pt2")
    result = {"run": str(run.path), "frames": frames, "updates": updates, "eval": last_eval,
              "policy": str(run.path / "policy.pt2") if cfg.export else None}
    run.write_json("result.json", result)
    return result
