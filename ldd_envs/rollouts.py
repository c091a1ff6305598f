"""Rollouts of a policy in an ldd environment, written as a dataset (``ldd-data ingest rollouts``,
defined in ``ldd_envs.commands``).

Episode ``i`` of a run is fully named by (env id, env arguments, policy, split, seed, i): that slot's
hash is its source key, so a rerun skips episodes already written and a longer run extends a
shorter one. The environment is reset with a seed drawn from (seed, i) and the policy seeded the same
way, so deterministic environments give identical trajectories for identical seeds.

A trajectory of T actions is T+1 steps: step t holds the observation before action t, that action
(``logged``, or nothing with ``action_free``) and the reward it earned; the last step holds the final
observation and no action. Action-free is the default, as the paper's demonstrations are.
"""
from __future__ import annotations

import functools
import hashlib
import inspect
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from ldd_data import Episode, parallel
from ldd_data.format.schema import Provenance, normalise_fields
from ldd_data.sources.report import REPORT, IngestReport

from . import env_class, make, make_policy

__all__ = ["REPORT", "ingest_rollouts", "play", "slot_key"]
CONVERTER = "ldd.rollouts"
CONVERTER_VERSION = "1"


def slot_key(env_id: str, env_kwargs: dict, policy: str, split: str, seed: int, index: int) -> str:
    spec = json.dumps({"env": env_id, "kwargs": env_kwargs, "policy": policy, "split": split, "seed": seed,
                       "index": index}, sort_keys=True)
    return hashlib.sha256(spec.encode()).hexdigest()


def _seeds(seed: int, index: int) -> tuple[int, int]:
    s = np.random.SeedSequence([seed, index]).generate_state(2)
    return int(s[0]), int(s[1])


def play(env, policy, seed: int, index: int, max_steps: int | None = None) -> dict[str, Any]:
    """One episode: per-step values, actions, rewards, and how it ended."""
    env_seed, policy_seed = _seeds(seed, index)
    obs, info = env.reset(seed=env_seed)
    policy.reset(env, seed=policy_seed)
    steps, actions, rewards = [env.step_values(obs)], [], []
    end, t = "max_steps", 0
    limit = max_steps if max_steps is not None else 10**9
    while t < limit:
        a = policy.act(obs, env)
        obs, r, term, trunc, info = env.step(a)
        actions.append(env.action_value(a) if hasattr(env, "action_value") else int(a))
        rewards.append(float(r))
        steps.append(env.step_values(obs))
        t += 1
        if term or trunc:
            end = "terminated" if term else "truncated"
            break
    return {"steps": steps, "actions": actions, "rewards": rewards, "info": info, "end": end,
            "episode": env.episode_values(), "env_seed": env_seed}


def _convert(w, index: int, env_id: str, env_kwargs: dict, policy: str, split: str, seed: int,
             max_steps: int | None, action_free: bool, known: frozenset[str],
             codec: str = "blosc") -> dict[str, Any]:
    w.set_codec(codec)  # the writer is the worker's own (parallel.run makes it)
    key = slot_key(env_id, env_kwargs, policy, split, seed, index)
    entry = {"source": f"rollout:{env_id}:{policy}/{split}/seed={seed}/{index}", "sha256": key}
    if key in known or w.has_source(key):
        return {**entry, "status": "skipped", "steps": 0}
    env = _env_cache(env_id, json.dumps(env_kwargs, sort_keys=True))
    pol = make_policy(policy, env, seed=None)
    ep = play(env, pol, seed, index, max_steps)
    cols: dict[str, Any] = {}
    names = ep["steps"][0].keys()
    for name in names:
        vals = [s[name] for s in ep["steps"]]
        cols[name] = np.stack(vals) if isinstance(vals[0], np.ndarray) else vals
    n = len(ep["steps"])
    if not action_free:
        cols["action"] = ep["actions"] + [None]
        cols["action_source"] = ["logged"] * (n - 1) + ["none"]
    cols["reward"] = ep["rewards"] + [None]
    info = ep["info"]
    lang = ep["episode"]
    with w.source(key, path=entry["source"], converter=CONVERTER, converter_version=CONVERTER_VERSION,
                  licence=lang.get("licence")):
        w.add_episode(_episode(cols, env_id, policy, split, lang, info, ep, seed, index, max_steps, key))
    return {**entry, "status": "ok", "steps": n, "won": bool(info.get("won"))}


def _episode(cols, env_id, policy, split, lang, info, ep, seed, index, max_steps, key):
    return Episode(
        steps=cols, source=f"rollout:{env_id}:{policy}", split=split, task=lang.get("task"),
        manual=lang.get("manual"), goal=lang.get("goal"), instruction=lang.get("instruction"),
        won=bool(info.get("won")), score=float(sum(ep["rewards"])),
        death=info.get("reason") if info.get("lost") else None,
        provenance=Provenance(None, key, CONVERTER, CONVERTER_VERSION, lang.get("licence")),
        metadata={"env": env_id, "policy": policy, "seed": seed, "index": index, "env_seed": ep["env_seed"],
                  "max_steps": max_steps, "end": ep["end"], "lost": bool(info.get("lost")),
                  "reason": info.get("reason")})


@functools.lru_cache(maxsize=4)
def _env_cache(env_id: str, kwargs_json: str):
    return make(env_id, **json.loads(kwargs_json))


def ingest_rollouts(env_id: str, out: str | Path, episodes: int, policy: str = "expert", split: str = "train",
                    seed: int = 0, max_steps: int | None = None, action_free: bool = True, workers: int = 1,
                    env_kwargs: dict | None = None, progress: bool = True,
                    codec: str = "blosc", engine: str = "local") -> IngestReport:
    """Play ``episodes`` episodes into dataset ``out``; returns the report, also written to
    ``out/ingest-report.json``. ``codec``: of the dense arrays' chunks, "blosc" or "zstd" (smaller,
    slower to read). ``engine``: "local" (``workers`` processes) or "ray" (Ray tasks on ``workers``
    local CPUs, or the cluster at ``RAY_ADDRESS``; ``ldd_data.parallel``)."""
    out = Path(out)
    env_kwargs = dict(env_kwargs or {})
    if "split" not in env_kwargs and _takes_split(env_id):
        env_kwargs["split"] = split
    probe = make(env_id, **env_kwargs)  # fail fast on a bad id, arguments or policy
    fields = normalise_fields(probe.fields)
    make_policy(policy, probe)
    if hasattr(probe, "close"):
        probe.close()
    t0 = time.perf_counter()
    job = parallel.open_run(out, fields)  # holds out's writer lock until the run ends; merges leftovers
    recovered, known = job.recovered, job.known
    convert = functools.partial(_convert, env_id=env_id, env_kwargs=env_kwargs, policy=policy, split=split,
                                seed=seed, max_steps=max_steps, action_free=action_free, known=known,
                                codec=codec)
    idx = list(range(episodes))
    chunks = [idx[i::max(1, workers)] for i in range(max(1, workers))]
    entries, problems = [], []
    bar = tqdm(total=episodes, desc=f"rollouts {env_id}:{policy}", unit="ep", disable=not progress)
    steps = wins = done = 0
    for e in job.run(chunks, convert, problems, engine=engine):
        entries.append(e)
        steps += e["steps"]
        if e["status"] == "ok":
            done += 1
            wins += e["won"]
        bar.update(1)
        bar.set_postfix(refresh=False, steps=steps, won=f"{wins / max(done, 1):.2f}")
    bar.close()
    ok = [e for e in entries if e["status"] == "ok"]
    win_rate = float(np.mean([e["won"] for e in ok])) if ok else None
    report = IngestReport({"episodes": episodes}, "steps", entries, problems, time.perf_counter() - t0,
                          {"win_rate": win_rate, "recovered_episodes": recovered, "workers": workers,
                           "engine": engine},
                          shown=("win_rate",))
    return report.write(out)


def _takes_split(env_id: str) -> bool:
    return "split" in inspect.signature(env_class(env_id)[0]).parameters
