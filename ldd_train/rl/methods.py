"""The methods ``ldd-train rl --method`` offers, each a preset of a few settings, and the
per-environment defaults of the paper's hyperparameter table (appendix D).

Naming trap kept visible: the paper's "LDD-init" is LDD *without* initialisation (our
``ldd-no-init``) and its "LDD-distill" is LDD *without* distillation (our ``ldd-no-distill``).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from dataclasses import dataclass

from ..config import ConfigError
from .config import RLConfig


@dataclass(frozen=True)
class Method:
    name: str
    paper: str          # the paper's name for it
    init: str           # teacher | none
    distill: bool       # alpha_d > 0 (the environment's value unless --alpha-d)
    shaping: bool       # reward minus beta * the teacher's next-observation mismatch


METHODS: dict[str, Method] = {m.name: m for m in (
    Method("rl", "RL (tabula rasa)", "none", False, False),
    Method("ldd", "LDD", "teacher", True, False),
    Method("ldd-no-init", "LDD-init (no initialisation)", "none", True, False),
    Method("ldd-no-distill", "LDD-distill (no distillation)", "teacher", False, False),
    Method("reward", "reward shaping", "none", False, True),
)}


@dataclass(frozen=True)
class EnvDefaults:
    entropy_cost: float
    baseline_cost: float
    optimizer: str
    lr: float
    optim_eps: float
    adam_beta1: float
    alpha_d: float      # not in the paper: what the upstream code used


# Appendix D, table "Hyperparameter settings"; alpha_d from the upstream code (1.0 SILG, 0.01 Messenger).
ENV_DEFAULTS: dict[str, EnvDefaults] = {
    "rtfm": EnvDefaults(0.05, 0.5, "rmsprop", 5e-5, 0.01, 0.9, 1.0),
    "messenger": EnvDefaults(0.05, 0.5, "adam", 1e-4, 1e-6, 0.99, 0.01),
    "nethack": EnvDefaults(0.001, 0.25, "adam", 1e-4, 1e-6, 0.99, 1.0),
    "alfworld": EnvDefaults(0.05, 0.5, "rmsprop", 5e-4, 0.01, 0.9, 1.0),
    "touchdown": EnvDefaults(0.05, 0.5, "rmsprop", 5e-4, 0.01, 0.9, 1.0),
    # the toy environment is not in the paper: settings that learn it in seconds, SILG's alpha_d
    "two-exits": EnvDefaults(0.01, 0.5, "adam", 1e-3, 1e-8, 0.9, 1.0),
}
FALLBACK = EnvDefaults(0.01, 0.5, "adam", 3e-4, 1e-8, 0.9, 1.0)


def env_defaults(env_id: str) -> EnvDefaults:
    for prefix, d in ENV_DEFAULTS.items():
        if env_id.startswith(prefix):
            return d
    return FALLBACK


def resolve_method(cfg: RLConfig) -> RLConfig:
    """Fill the settings left unset from the method preset and the environment's defaults."""
    if cfg.method not in METHODS:
        raise ConfigError(f"unknown --method {cfg.method!r}; known: "
                         + ", ".join(f"{m.name} ({m.paper})" for m in METHODS.values()))
    m, d = METHODS[cfg.method], env_defaults(cfg.env)
    if cfg.algo not in ("impala", "ppo"):
        raise ConfigError(f"unknown --algo {cfg.algo!r}; known: impala, ppo")
    if cfg.distill_steps not in ("all", "first"):
        raise ConfigError(f"--distill-steps {cfg.distill_steps!r}: use all or first")
    if cfg.distill_loss not in ("mse", "l2"):
        raise ConfigError(f"--distill-loss {cfg.distill_loss!r}: use mse or l2")
    init = cfg.init or m.init
    if init not in ("teacher", "none") and not Path(init).exists():  # a path: models/agent_file.load_init
        raise ConfigError(f"--init {init!r}: use teacher, none, or an agent / teacher file (ldd-train bc, "
                          f"pretrain)")
    alpha_d = cfg.alpha_d if cfg.alpha_d is not None else (d.alpha_d if m.distill else 0.0)
    optimizer = cfg.optimizer or d.optimizer
    if optimizer not in ("adam", "rmsprop"):
        raise ConfigError(f"--optimizer {optimizer!r}: use adam or rmsprop")
    return dataclasses.replace(
        cfg, init=init, alpha_d=float(alpha_d), optimizer=optimizer,
        entropy_cost=d.entropy_cost if cfg.entropy_cost is None else cfg.entropy_cost,
        baseline_cost=d.baseline_cost if cfg.baseline_cost is None else cfg.baseline_cost,
        lr=d.lr if cfg.lr is None else cfg.lr,
        optim_eps=d.optim_eps if cfg.optim_eps is None else cfg.optim_eps,
        adam_beta1=d.adam_beta1 if cfg.adam_beta1 is None else cfg.adam_beta1,
        shaping_beta=cfg.shaping_beta if m.shaping else 0.0)


def needs_teacher(cfg: RLConfig) -> bool:
    """Whether the resolved config uses a teacher (init, distillation or shaping)."""
    return cfg.init == "teacher" or cfg.alpha_d > 0 or cfg.shaping_beta > 0
