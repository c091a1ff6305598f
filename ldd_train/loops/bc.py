"""``ldd-train bc``: behavioural cloning. The RL agent (``models.agent.Agent``: an encoder of the registry
+ policy and value heads) trained by cross-entropy on a dataset's logged actions, or on a label set's
(``--labels NAME``: the pseudo-actions ``ldd-data label`` wrote); ``RUN_DIR/agent.pt`` is then a valid
``ldd-train rl --init``. With ``--env`` the clone is also played on the environment's held-out split at
the end (greedy and sampled win rates in ``eval.json``), and takes the environment's action count.

Reads top to bottom: the dataset (with its label set), the held-out episodes (pretraining's rule),
random windows from the stream, the agent (recurrent, from a zero state at each window's start; its
policy layer starts from the training actions' log-frequencies, see ``start_policy``), the loop
(logits at each step -> cross-entropy on the steps whose action is known -> AdamW), held-out action
accuracy, checkpoints (resume exactly with ``--resume``), and at the end ``agent.pt``.
"""
from __future__ import annotations

import logging
import time
from typing import Any

import torch

import ldd_data

from ..config import InputError, to_dict
from ..data import WindowStream
from ..models.agent import Agent
from ..models.agent_file import save_agent
from ..objectives.inverse import action_terms, step_targets
from ..registry import resolve
from .configs import BcConfig
from .harness import (action_row, action_sums, add_action_terms, due, open_metrics, optimise,
                      progress_bar, resolve_run, resume_from, save_checkpoint, selection_summary,
                      training_device, write_run_files)
from .idm import dataset_actions, input_fields, majority_action
from .pretrain import episode_sets, field_infos, stream_selection

log = logging.getLogger(__name__)

CHECKPOINT_VERSION = 1
RESUMABLE_CHANGES = {"steps", "checkpoint_every", "log_every", "progress", "threads", "prefetch", "device",
                     "keep_checkpoints", "env_episodes"}
METRIC_COLUMNS = ["loss", "acc", "count", "frames_per_s", "elapsed_s"]
ACTION_COLUMNS = ("action", "action_confidence")
PRIOR_EPISODES = 5000   # training episodes whose actions set the policy's starting bias


def time_major(batch: dict[str, torch.Tensor], names) -> dict[str, torch.Tensor]:
    return {n: batch[n].transpose(0, 1) for n in names}


def clone_terms(agent: Agent, batch: dict[str, torch.Tensor], min_confidence: float
                ) -> dict[str, torch.Tensor]:
    """Cross-entropy of the agent's policy against the batch's known actions."""
    out = agent(time_major(batch, agent.inputs), None, batch["done"].transpose(0, 1))
    action, valid = step_targets(batch, min_confidence)
    return action_terms(out.logits, action.transpose(0, 1), valid.transpose(0, 1))


def start_policy(agent: Agent, counts: dict[int, int]) -> list[float]:
    """Set the policy layer for cloning: default-scale weights (not RL's near-uniform 0.01 start) and the
    bias at the log-frequency of each training action (add-one smoothed); returns those frequencies.

    Why: from a uniform start the first thing the loss can lower is the action marginal (a game's expert
    never waits, say: ln 5 -> ln 4), and Adam reached it fastest by driving the recurrent core into
    saturation, a constant ``rep`` of +-1 with no gradient left to the encoder. On RTFM s1 the clone then
    stayed at ln 4 and chance accuracy however long it ran. With the marginal already in the bias there
    is nothing to gain that way, and the core stays responsive."""
    n = agent.n_actions
    freq = torch.ones(n, dtype=torch.float64)
    for a, c in counts.items():
        if 0 <= a < n:
            freq[a] += c
    freq /= freq.sum()
    with torch.no_grad():
        agent.policy.fc.reset_parameters()
        agent.policy.fc.bias.copy_(freq.log().to(agent.policy.fc.bias.dtype))
    return [round(float(f), 6) for f in freq]


def play(agent: Agent, vocabs, cfg: BcConfig) -> dict[str, Any]:
    """Greedy and sampled win rates of the clone on ``cfg.env_episodes`` held-out episodes."""
    from ..rl import observations
    from ..rl.acting import AgentActor
    from ..rl.envs import make_env
    from ..rl.evaluation import evaluate
    probe = make_env(cfg.env, cfg.env_split, cfg.env_args)
    obs, _ = probe.reset(seed=0)
    conv = observations.for_agent(probe, obs, teacher=agent, vocabs=vocabs)
    agent.eval()
    chooser = AgentActor(agent, conv, None, torch.Generator().manual_seed(cfg.seed + 7919))
    return evaluate(chooser, cfg.env, cfg.env_split, cfg.env_episodes, seed=cfg.seed, env_args=cfg.env_args)


def env_actions(cfg: BcConfig) -> int:
    from ..rl.envs import make_env
    return int(make_env(cfg.env, cfg.env_split, cfg.env_args).action_space.n)


# --------------------------------------------------------------------------- the loop
def train_bc(cfg: BcConfig, resume: bool = False, changed: set[str] | None = None) -> dict[str, Any]:
    cfg, run, start = resolve_run(BcConfig, cfg, set(changed or ()), resume, "bc", RESUMABLE_CHANGES)
    device = training_device(cfg)
    source = resolve(cfg.dataset)
    ds = ldd_data.open(source, labels=cfg.labels or None)
    n_actions = cfg.n_actions or (env_actions(cfg) if cfg.env else 0) or \
        (ds.labels.manifest["n_actions"] if cfg.labels else dataset_actions(ds))
    if not n_actions:
        raise InputError(f"{source}: no actions to clone (no logged actions: label it with ldd-data label "
                         f"and pass --labels NAME)")
    encoder, step_fields, episode_text = input_fields(ds, cfg.model, cfg.drop)
    step_fields = [n for n in step_fields if n not in ACTION_COLUMNS]
    train_sel, eval_sel = episode_sets(ds, cfg)
    if not train_sel["episodes"]:
        raise InputError(f"{source}: no training episodes ({selection_summary(train_sel)})")
    read = [*step_fields, *(n for n in ACTION_COLUMNS if n in ds.field_names)]

    def stream(sel: dict, **kw) -> WindowStream:
        return WindowStream(ds, batch_size=cfg.batch_size, seq_len=cfg.seq_len, mode="random", fields=read,
                            text_len=cfg.text_len, episode_text=episode_text,
                            episode_text_len=cfg.episode_text_len, **stream_selection(sel), **kw)

    train = stream(train_sel, seed=cfg.seed, prefetch=cfg.prefetch)
    infos = {n: f for n, f in field_infos(train, episode_text).items() if n not in ACTION_COLUMNS}
    torch.manual_seed(cfg.seed)
    agent = Agent.for_fields(infos, n_actions, encoder, cfg.model_args).to(device)
    _, counts = majority_action(ds, train_sel["episodes"][:PRIOR_EPISODES])
    prior = start_policy(agent, counts)
    opt = torch.optim.AdamW(agent.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    step, acc = 0, action_sums()
    if start is not None:
        step, acc = resume_from(run, start, "bc", "a bc", CHECKPOINT_VERSION, agent, opt, train)
    labels_info = {"name": cfg.labels, "model": ds.labels.manifest["model"]} if cfg.labels else None
    write_run_files(run, {
        "config": to_dict(cfg), "agent": agent.spec(),
        "parameters": sum(p.numel() for p in agent.parameters()),
        "dataset": {"source": source, "name": ds.name, "fields": step_fields, "episode_text": episode_text,
                    "labels": labels_info, "action_prior": prior, "train": selection_summary(train_sel),
                    "eval": selection_summary(eval_sel)}}, train_sel, eval_sel)
    metrics = open_metrics(run, METRIC_COLUMNS, start, resume)
    bar = progress_bar(cfg, step, "bc")
    it, t0 = iter(train), time.perf_counter()
    t_row = t0
    while step < cfg.steps:
        batch = {k: v.to(device) for k, v in next(it).items()}
        terms = clone_terms(agent, batch, cfg.min_confidence)
        optimise(opt, terms["loss"], agent.parameters(), cfg.grad_clip)
        step += 1
        add_action_terms(acc, terms, batch["mask"].sum())
        if due(step, cfg.log_every, cfg.steps):
            now = time.perf_counter()
            row = action_row(acc, now - t0, now - t_row)
            t_row = now
            metrics.log(step, "train", row)
            bar.set_postfix(loss=f"{row['loss']:.3f}", acc=f"{row['acc']:.3f}")
            acc = action_sums()
        if due(step, cfg.checkpoint_every, cfg.steps):
            save_checkpoint(run, step, "bc", CHECKPOINT_VERSION, cfg, agent, opt, train, acc)
        bar.update(1)
    bar.close()
    held = {}
    if eval_sel["episodes"] and cfg.eval_batches:
        agent.eval()
        tally = {"right": 0.0, "count": 0.0}
        with torch.no_grad():
            for b in stream(eval_sel, seed=cfg.seed + 1, vocabs=train.vocabs, num_batches=cfg.eval_batches,
                            prefetch=0):
                t = clone_terms(agent, {k: v.to(device) for k, v in b.items()}, 0.0)
                tally["right"] += float(t["right"])
                tally["count"] += float(t["count"])
        held = {"action_accuracy": tally["right"] / max(tally["count"], 1.0), "count": tally["count"]}
        metrics.log(step, "eval", {"acc": held["action_accuracy"], "count": held["count"]})
    played = play(agent.cpu(), train.vocabs, cfg) if cfg.env else {}
    metrics.close()
    result = {"run": str(run.path), "steps": step, "n_actions": n_actions, "labels": labels_info,
              "held_out": held, "env": {"id": cfg.env, "split": cfg.env_split, **played} if cfg.env else None}
    run.write_json("eval.json", result)
    save_agent(agent, run.path / "agent.pt", extra={
        "config": to_dict(cfg), "steps": step, "eval": result, "dataset": source, "labels": labels_info,
        "vocabs": {n: v.to_json() for n, v in train.vocabs.items()}})
    run.write_json("result.json", result)
    return result
