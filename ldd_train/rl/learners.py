"""The learners by name (``--algo``), and scoring an exported policy (``ldd-train evaluate-policy``)."""
from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np

from ..config import ConfigError, InputError
from ..runs import RunDir
from .config import RLConfig

ALGOS = ("impala", "ppo")


def train(cfg: RLConfig, resume: bool = False, changed: set[str] | None = None) -> dict[str, Any]:
    """Run (or, with ``resume``, continue) ``cfg.algo``; a resumed run keeps its saved algorithm."""
    changed = set(changed or ())
    algo = cfg.algo
    if resume and cfg.out and "algo" not in changed and (Path(cfg.out) / "config.json").exists():
        algo = RunDir(cfg.out).read_json("config.json")["config"].get("algo", algo)
    if algo == "impala":
        from .impala import train as run
    elif algo == "ppo":
        from .ppo import train as run
    else:
        raise ConfigError(f"unknown --algo {algo!r}; known: {', '.join(ALGOS)}")
    return run(cfg, resume=resume, changed=changed)


def evaluate_policy(policy: str, env_id: str, episodes: int = 200, split: str = "test", seed: int = 0,
                    env_args: dict | None = None, n_envs: int = 16, modes=("greedy",
                                                                           "sampled")) -> dict[str, Any]:
    """Win rate (95% Wilson interval), mean return and length of an exported policy (``policy.pt2``)
    or any ``ldd_envs`` policy name (expert, random) on held-out episodes."""
    import ldd_envs

    from .envs import make_env
    from .evaluation import PolicyChooser, evaluate
    try:
        probe = make_env(env_id, split, env_args)
    except KeyError as e:   # an unknown id: the message lists the known ones
        raise ConfigError(f"--env: {e.args[0]}") from None

    first = []

    def factory(i: int):
        # loading (and checking) an exported archive is slow: later slots copy the first one's program,
        # each keeping its own recurrent state
        if not first or not hasattr(first[0], "module"):
            try:
                p = ldd_envs.make_policy(policy, probe, seed=seed + i)
            except ValueError as e:   # not a policy name, or a file the checkpoint loader refuses
                raise InputError(f"--policy {e}") from None
            first.append(p)
            return p
        p = copy.copy(first[0])
        p.module = copy.deepcopy(first[0].module)
        p.rng = np.random.default_rng(seed + i)
        return p
    chooser = PolicyChooser(factory, env_id, split, env_args, seed)
    res = evaluate(chooser, env_id, split, episodes, seed=seed, n_envs=n_envs, env_args=env_args, modes=modes)
    return {"policy": policy, "env": env_id, "split": split, **res}
