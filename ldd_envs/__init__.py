"""ldd_envs: the language-grounding environments (RTFM, Messenger, NetHack) with their experts.

``make(env_id, **kwargs)`` builds an environment; ``make_policy(name, env, seed)`` a policy
(``expert``, ``random``, a policy the game offers such as NetHack's ``walk``, or the path of an
exported policy, see ``checkpoint.py``).
"""
from __future__ import annotations

import importlib
from typing import Any

from .base import LddEnv, Policy, RandomPolicy

# env id -> "module:Class" and default keyword arguments; modules are imported on first use.
REGISTRY: dict[str, tuple[str, dict[str, Any]]] = {}
# env id -> "module:Class" of its scripted expert
EXPERTS: dict[str, str] = {}


# env id -> {policy name: "module:Class"}: policies of one game beyond expert and random
POLICIES: dict[str, dict[str, str]] = {}
# subpackages whose import registers their environments
_PACKAGES = ("ldd_envs.rtfm", "ldd_envs.messenger")


def register(env_id: str, entry: str, expert: str | None = None, policies: dict[str, str] | None = None,
             **defaults) -> None:
    REGISTRY[env_id] = (entry, defaults)
    if expert:
        EXPERTS[env_id] = expert
    if policies:
        POLICIES[env_id] = dict(policies)


def _discover() -> None:
    for name in _PACKAGES:
        try:
            importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name != name:
                raise


def env_ids() -> list[str]:
    _discover()
    return sorted(REGISTRY)


def _load(entry: str):
    mod, _, name = entry.partition(":")
    return getattr(importlib.import_module(mod), name)


def env_class(env_id: str) -> tuple[type, dict[str, Any]]:
    """The class and default arguments registered for ``env_id``."""
    if env_id not in REGISTRY:
        _discover()
    try:
        entry, defaults = REGISTRY[env_id]
    except KeyError:
        raise KeyError(f"unknown environment {env_id!r}; known: {', '.join(sorted(REGISTRY))}") from None
    return _load(entry), defaults


def make(env_id: str, **kwargs) -> LddEnv:
    cls, defaults = env_class(env_id)
    env = cls(**{**defaults, **kwargs})
    env.env_id = env_id
    return env


def make_policy(name: str, env: LddEnv, seed: int | None = None) -> Policy:
    if name == "random":
        return RandomPolicy(seed)
    if name in POLICIES.get(env.env_id, {}):
        return _load(POLICIES[env.env_id][name])(seed=seed)
    if name == "expert":
        if env.env_id not in EXPERTS:
            raise KeyError(f"{env.env_id} has no scripted expert")
        return _load(EXPERTS[env.env_id])(seed=seed)
    if name.endswith((".pt", ".pt2", ".pth", ".ts")) or "/" in name:
        from .checkpoint import CheckpointPolicy
        return CheckpointPolicy(name, seed=seed)
    extra = sorted(POLICIES.get(env.env_id, {}))
    raise ValueError(f"policy {name!r} for {env.env_id}: use expert, "
                     f"random{''.join(', ' + p for p in extra)} "
                     f"or the path of an exported policy (ldd_envs/checkpoint.py)")


register("nethack", "ldd_envs.nethack:NetHackEnv", policies={"walk": "ldd_envs.nethack:WalkPolicy"})
register("two-exits-v0", "ldd_envs.exits:TwoExitsEnv", expert="ldd_envs.exits:ExitsExpert")
register("symtouchdown-v0", "ldd_envs.touchdown:SymTouchdownEnv",
         expert="ldd_envs.touchdown:ShortestPathExpert")
register("alfworld-v0", "ldd_envs.alfworld:AlfworldEnv", expert="ldd_envs.alfworld:HandcodedExpert")


__all__ = ["LddEnv", "Policy", "RandomPolicy", "REGISTRY", "EXPERTS", "POLICIES", "register", "make",
           "make_policy", "env_ids", "env_class"]
