"""Agent files (``RUN_DIR/agent.pt`` of ``ldd-train bc``): the RL agent's spec and weights plus ``extra``
(training config, held-out scores, the vocabularies its token ids mean), plain data written atomically
and read with ``weights_only=True`` (``runs.load_plain``).

``ldd-train rl --init PATH`` starts from one (:func:`load_init`): an agent file gives the whole agent
(encoder, policy and value heads); a teacher file (``ldd-train pretrain``, ``--objective vae``
included) gives its encoder, the heads fresh (on ALFWorld the command scorer), as ``--teacher PATH
--init teacher`` does.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple

import torch

from ..config import ConfigError, InputError
from ..runs import UnsafeFileError, load_plain
from .agent import Agent

AGENT_FILE_VERSION = 1


def write_model_file(path: str | Path, kind: str, model, extra: dict | None = None, version: int = 1) -> None:
    """A model file of ``kind``: its spec, weights and ``extra``, plain data written atomically (the
    agent files here, ``idm.pt`` of ``ldd-train idm``)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"version": version, "kind": kind, "spec": model.spec(), "state_dict": model.state_dict(),
                "extra": extra or {}}, tmp)
    tmp.replace(path)


def read_model_file(path: Path, kind: str, cls, what: str, not_ours: str, unusable: str,
                    map_location: Any = "cpu") -> tuple[Any, dict]:
    """(model of ``cls``, extra) from a file :func:`write_model_file` wrote; a file of another kind, or
    one that does not build, is an UnsafeFileError naming it (``not_ours`` / ``unusable``: what it is
    not, as the error says it)."""
    blob = load_plain(path, map_location, what=what)
    if not isinstance(blob, dict) or blob.get("kind") != kind or "spec" not in blob:
        raise UnsafeFileError(f"{path}: not {not_ours}")
    try:
        model = cls.from_spec(blob["spec"])
        model.load_state_dict(blob["state_dict"])
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise UnsafeFileError(f"{path}: not {unusable} ({type(e).__name__}: {e})") from None
    return model, blob.get("extra", {})


def save_agent(agent: Agent, path: str | Path, extra: dict | None = None) -> None:
    write_model_file(path, "agent", agent, extra, AGENT_FILE_VERSION)


def load_agent(path: str | Path, map_location: Any = "cpu") -> tuple[Agent, dict]:
    """(agent, extra) from an agent file or a run directory holding ``agent.pt``."""
    path = Path(path)
    if path.is_dir():
        path = path / "agent.pt"
    return read_model_file(path, "agent", Agent, what="agent",
                           not_ours="an ldd agent file (made by ldd-train bc)", unusable="a usable ldd agent",
                           map_location=map_location)


class Init(NamedTuple):
    """What ``--init PATH`` gives: a whole ``agent`` (agent file) or a ``teacher`` model whose encoder
    the agent takes (teacher file), the vocabularies of its token ids, and its identity."""
    agent: Agent | None
    teacher: Any
    vocabs: dict
    info: dict


def load_init(path: str | Path, n_actions: int) -> Init:
    """An agent file (or a bc run directory) or a teacher file (or a pretraining run directory)."""
    from .teacher import load_teacher
    p = Path(path)
    if p.is_dir():
        p = p / "agent.pt" if (p / "agent.pt").is_file() else p / "teacher.pt"
    if not p.is_file():
        raise InputError(f"--init {path}: no agent.pt or teacher.pt there (expected a run directory "
                         f"of ldd-train bc or pretrain, or the file itself)")
    blob = load_plain(p, what="initialisation")
    info = {"path": str(p.resolve())}
    if isinstance(blob, dict) and blob.get("kind") == "agent":
        agent, extra = load_agent(p)
        if agent.n_actions != int(n_actions):
            raise ConfigError(f"--init {path}: the agent has {agent.n_actions} actions, the environment "
                              f"{n_actions}")
        return Init(agent, None, extra.get("vocabs", {}), {**info, "kind": "agent", "spec": agent.spec()})
    model, extra = load_teacher(p)
    return Init(None, model, extra.get("vocabs", {}), {**info, "kind": "teacher", "spec": model.spec(),
                                                       "objective": extra.get("objective", "dynamics")})


def init_agent(init: Init, fields: dict, n_actions: int, settings: dict | None = None) -> Agent:
    """A fresh agent from ``init`` (a copy each call), reading ``fields`` (the observation converter's).

    An agent file's agent is copied whole: its policy head is the one it was trained with. A teacher
    file gives the encoder, and ``settings`` (the converter's ``encoder_settings``) add what the
    observations lay out for it: the command scorer where the environment lists its actions as text
    (ALFWorld), so the policy there scores commands as with ``--teacher PATH --init teacher``, not a
    head over slots whose meaning changes every step (docs/alfworld.md)."""
    if init.agent is not None:
        agent = Agent.from_spec(init.agent.spec())
        agent.load_state_dict(init.agent.state_dict())
    else:
        agent = Agent.from_teacher(init.teacher, n_actions, init=True, settings=settings)
    if set(agent.inputs) - set(fields):
        raise ConfigError(f"--init {init.info['path']}: the agent reads {sorted(agent.inputs)}, the "
                          f"observations give {sorted(fields)} (a --teacher of another shape?)")
    return agent
