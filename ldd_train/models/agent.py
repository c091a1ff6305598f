"""The RL agent (an encoder from the registry + policy and value heads on ``rep``) and the frozen
teacher that LDD distils from.

Time-major, as the learners and V-trace are: every tensor is ``[T, B, ...]``. Encoders read
``[B, T, ...]``; both classes transpose at their boundary and nowhere else. ``done [T, B]`` marks the
last step of an episode: the recurrent state is reset *after* that step (the encoders' convention),
which is what an actor sees: it acts on ``obs[t]``, the environment reports the episode over, and
``obs[t + 1]`` is the next episode's first.

The paper's model (section 3.3): ``pi(s) = f_pi(f_rep(s))``, ``V(s) = f_V(f_rep(s))``; ``f_rep`` is the
pretrained dynamics model's encoder (``--init teacher``: ``Agent.from_teacher``) or a fresh one of
the same architecture (``init="none"``), so the student's ``rep`` can be compared with the teacher's.

Command scoring: when the encoder was built to score commands (the text encoder with
``command_scorer=True``; ``rl.observations`` then gives its command list as ``[T, B, K, Lc]`` rows, K = the
number of actions, or under the key its ``command_rows`` names, beside the teacher's one-text layout), the
policy logits are the encoder's ``score_commands`` of each slot's command (masked by ``action_mask`` as
always) and there is no slot head: the policy prefers a command for its words, wherever the environment
lists it (docs/alfworld.md).
"""
from __future__ import annotations

from typing import Any, NamedTuple

import torch
from torch import nn

from . import ENCODERS, DynamicsModel, FieldInfo, PolicyHead, ValueHead, default_encoder

AGENT_VERSION = 1
MASKED_LOGIT = -1e9   # invalid actions: a large negative finite logit (exp -> 0, no inf - inf = NaN)


class AgentOutput(NamedTuple):
    logits: torch.Tensor   # [T, B, A], invalid actions at MASKED_LOGIT when obs has action_mask
    value: torch.Tensor    # [T, B]
    rep: torch.Tensor      # [T, B, D]
    state: Any             # the encoder's recurrent state after the last step (None: feed-forward)


class TeacherOutput(NamedTuple):
    rep: torch.Tensor                 # [T, B, D]
    prediction: torch.Tensor | None   # [T, B, *target] predicted ids of the NEXT observation's target
    state: Any


def batch_major(obs: dict[str, torch.Tensor], names) -> dict[str, torch.Tensor]:
    """The fields ``names`` of time-major ``obs`` ([T, B, ...]) as the encoders read them ([B, T, ...])."""
    missing = [n for n in names if n not in obs]
    if missing:
        raise KeyError(f"the observation lacks the model's input fields {missing}; it has {sorted(obs)}")
    return {n: obs[n].transpose(0, 1) for n in names}


def mask_logits(logits: torch.Tensor, action_mask: torch.Tensor | None) -> torch.Tensor:
    """Logits with invalid actions (``action_mask`` False, same leading shape) set to ``MASKED_LOGIT``
    (or the dtype's smallest value / 4 for half precision, where -1e9 does not fit)."""
    if action_mask is None:
        return logits
    low = max(MASKED_LOGIT, torch.finfo(logits.dtype).min / 4)
    return logits.masked_fill(~action_mask.to(torch.bool), low)


class Agent(nn.Module):
    """``Agent(encoder_name, fields, n_actions, settings)``: ``encoder_name`` from ``ENCODERS``,
    ``fields`` the :class:`FieldInfo` of the inputs (as a teacher's or ``rl.observations``' give
    them), ``settings`` the encoder's keyword arguments."""

    def __init__(self, encoder_name: str, fields: dict[str, FieldInfo], n_actions: int,
                 settings: dict | None = None):
        super().__init__()
        if encoder_name not in ENCODERS:
            raise KeyError(f"unknown encoder {encoder_name!r}; known: {sorted(ENCODERS)}")
        if int(n_actions) < 1:
            raise ValueError(f"n_actions must be >= 1, not {n_actions!r}")
        self.encoder_name, self.fields = encoder_name, dict(fields)
        self.n_actions, self.settings = int(n_actions), dict(settings or {})
        self.encoder = ENCODERS[encoder_name](self.fields, **self.settings)
        self.scored = self._scored_field()
        # the policy: the encoder's command scores, or a head over the action slots
        self.policy = PolicyHead(self.encoder.rep_dim, self.n_actions) if self.scored is None else None
        self.value = ValueHead(self.encoder.rep_dim)
        last = self.policy.fc if self.policy is not None else self.encoder.command_query
        with torch.no_grad():   # a near-uniform first policy (small last layer, as CleanRL's 0.01 init)
            last.weight.mul_(0.01)
            last.bias.zero_()

    def _scored_field(self) -> str | None:
        """The observation key of the command rows whose scores are the policy's logits, or None (a
        slot head)."""
        if getattr(self.encoder, "command_query", None) is None:
            return None
        if getattr(self.encoder, "command_rows", ""):   # beside the field (checked on each call)
            return self.encoder.command_rows
        name = self.encoder.commands[0]
        shape = tuple(self.fields[name].shape)
        if len(shape) != 2 or shape[0] != self.n_actions:
            raise ValueError(f"the encoder scores commands, so field {name!r} must be [n_actions, command "
                             f"tokens] = [{self.n_actions}, Lc] rows, one command per action; it is {shape}")
        return name

    # ---------------------------------------------------------------- construction
    @classmethod
    def from_teacher(cls, teacher: DynamicsModel, n_actions: int, init: bool | str = True,
                     settings: dict | None = None) -> Agent:
        """An agent with the teacher's encoder architecture and fields. ``init`` True / "teacher":
        the encoder's weights are copied from the teacher (heads fresh); False / "none": fresh
        weights (the paper's "LDD-init" ablation, or tabula rasa with the teacher's shape).
        ``settings``: encoder settings added to the teacher's, only those that add a part the teacher
        lacks (``command_scorer``, ``command_rows``: that part starts fresh)."""
        if init not in (True, False, "teacher", "none"):
            raise ValueError(f"init must be 'teacher' or 'none', not {init!r}")
        extra = dict(settings or {})
        if set(extra) - {"command_scorer", "command_rows"}:
            raise ValueError(f"settings {sorted(extra)}: only command_scorer and command_rows may be added "
                             f"to a teacher's encoder")
        agent = cls(teacher.encoder_name, teacher.fields, n_actions, {**teacher.settings, **extra})
        if init in (True, "teacher"):
            missing, unexpected = agent.encoder.load_state_dict(teacher.encoder.state_dict(), strict=False)
            fresh = [k for k in missing if not k.startswith("command_query.")]
            if fresh or unexpected:
                raise ValueError(f"the teacher's encoder does not fit the agent's: missing {fresh}, "
                                 f"unexpected {unexpected}")
        return agent

    @classmethod
    def for_fields(cls, fields: dict[str, FieldInfo], n_actions: int, encoder: str | None = None,
                   settings: dict | None = None) -> Agent:
        """An agent for these fields with the named encoder, or the one that fits their kinds."""
        name = encoder or default_encoder({n: f.kind for n, f in fields.items()})
        return cls(name, fields, n_actions, settings)

    def spec(self) -> dict:
        return {"version": AGENT_VERSION, "encoder": self.encoder_name, "settings": self.settings,
                "n_actions": self.n_actions, "fields": {n: f.to_dict() for n, f in self.fields.items()}}

    @classmethod
    def from_spec(cls, spec: dict) -> Agent:
        if spec.get("version", AGENT_VERSION) != AGENT_VERSION:
            raise ValueError(f"agent spec version {spec.get('version')!r}; this code reads {AGENT_VERSION}")
        fields = {n: FieldInfo.from_dict(d) for n, d in spec["fields"].items()}
        return cls(spec["encoder"], fields, spec["n_actions"], spec.get("settings"))

    # ---------------------------------------------------------------- use
    @property
    def inputs(self) -> tuple[str, ...]:
        return self.encoder.inputs

    def initial_state(self, batch_size: int, device=None):
        return self.encoder.initial_state(batch_size, device)

    def forward(self, obs: dict[str, torch.Tensor], state=None,
                done: torch.Tensor | None = None) -> AgentOutput:
        """obs: ``[T, B, ...]`` tensors by field name, plus ``action_mask`` bool ``[T, B, A]`` when the
        environment has one; state: from ``initial_state`` or the previous call; done ``[T, B]``."""
        x = batch_major(obs, self.encoder.inputs)
        out = self.encoder(x, state, done.transpose(0, 1) if done is not None else None)
        rep = out.rep.transpose(0, 1)                                     # [T, B, D]
        if self.scored is None:
            logits = self.policy(rep)
        else:   # [B, T, K] scores of the slots' commands
            rows = x[self.scored] if self.scored in x else obs[self.scored].transpose(0, 1)
            if rows.dim() != 4 or rows.shape[2] != self.n_actions:
                raise ValueError(f"{self.scored!r} must be [T, B, n_actions={self.n_actions}, Lc] command "
                                 f"rows; got {tuple(obs[self.scored].shape)}")
            logits = self.encoder.score_commands(out.rep, rows).transpose(0, 1)
        logits = mask_logits(logits, obs.get("action_mask"))
        return AgentOutput(logits, self.value(rep), rep, out.state)


class FrozenTeacher:
    """The pretrained dynamics model as LDD's fixed teacher: eval mode, ``requires_grad_(False)``,
    every call under ``torch.no_grad()``. Not an ``nn.Module``, so it never joins a student's
    parameters, state dict or ``.train()``; the model it wraps is frozen in place (``Agent.from_teacher``
    copies weights, so a student made from the same model stays trainable).

    It keeps its own recurrent state over the unroll (never the student's): ``initial_state``, then
    ``rep`` / ``predict_next`` / ``__call__`` on ``[T, B, ...]`` observations, or ``step_state`` in
    an actor.
    """

    def __init__(self, model: DynamicsModel):
        self.model = model.eval().requires_grad_(False)

    @property
    def target(self) -> str:
        """The field whose next value the teacher predicts (reward shaping compares with it)."""
        return self.model.target

    @property
    def fields(self) -> dict[str, FieldInfo]:
        return self.model.fields

    @property
    def inputs(self) -> tuple[str, ...]:
        return self.model.inputs

    def to(self, device) -> FrozenTeacher:
        self.model.to(device)
        return self

    def parameters(self):
        return self.model.parameters()

    def initial_state(self, batch_size: int, device=None):
        return self.model.initial_state(batch_size, device)

    @torch.no_grad()
    def __call__(self, obs: dict[str, torch.Tensor], state=None, done: torch.Tensor | None = None,
                 predict: bool = True) -> TeacherOutput:
        """rep ``[T, B, D]``, and with ``predict`` the arg-max prediction of each step's *next*
        target ``[T, B, *target]`` (ids; logits are not kept: for NetHack they would be
        ``T x B x 24 x 80 x 256`` floats). Without ``predict`` only the encoder runs."""
        x = batch_major(obs, self.model.inputs)
        d = done.transpose(0, 1) if done is not None else None
        if not predict:
            out = self.model.encoder(x, state, d)
            return TeacherOutput(out.rep.transpose(0, 1), None, out.state)
        logits, out = self.model(x, state, d)
        return TeacherOutput(out.rep.transpose(0, 1), logits.argmax(-1).transpose(0, 1), out.state)

    def rep(self, obs: dict[str, torch.Tensor], state=None, done: torch.Tensor | None = None):
        """(rep ``[T, B, D]``, next state)."""
        out = self(obs, state, done, predict=False)
        return out.rep, out.state

    def predict_next(self, obs: dict[str, torch.Tensor], state=None, done: torch.Tensor | None = None):
        """(predicted next-target ids ``[T, B, *target]``, next state)."""
        out = self(obs, state, done, predict=True)
        return out.prediction, out.state

    def step_state(self, obs: dict[str, torch.Tensor], state=None, done: torch.Tensor | None = None):
        """The state after reading ``obs`` (an actor tracks it to hand the learner the teacher's state
        at the start of each unroll)."""
        return self(obs, state, done, predict=False).state
