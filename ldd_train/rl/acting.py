"""Acting with an agent: batched inference over a vector of environments, and the unroll an
actor writes (``T + 1`` steps of observations, ``T`` of actions, rewards and ends).

Layout of an unroll (``[T + 1, E, ...]`` per key): index t holds the observation ``obs[t]`` and what
followed it, ``action[t]``, ``reward[t]``, ``terminated[t]`` / ``truncated[t]`` (the episode ended
after that action; the next observation is then the reset one), ``final_value[t]`` (at a truncated
step, the acting model's value of the episode's real final observation, which the learners
bootstrap from), ``logits[t]`` and ``value[t]`` (the behaviour policy and its value). Index T holds
only ``obs[T]`` and ``value[T]``, the bootstrap observation and its value; ``obs[T]`` becomes
``obs[0]`` of the next unroll. ``state/<i>`` and ``teacher_state/<i>`` hold the recurrent states at
the start of the unroll, so the learner can replay it from exactly the state the actor had.
"""
from __future__ import annotations

from typing import Any
from collections.abc import Callable

import numpy as np
import torch
from torch.utils import _pytree as pytree

from .envs import EnvVector

STEP_KEYS = {"action": torch.int64, "reward": torch.float32, "terminated": torch.bool,
             "truncated": torch.bool,
             "final_value": torch.float32, "value": torch.float32}


def transition_targets(batch: dict[str, torch.Tensor], gamma: float, reward_clip: float = 0.0):
    """(rewards, discounts) ``[T, B]`` of an unroll for V-trace / GAE: rewards clipped to
    ``[-reward_clip, reward_clip]`` (0 = off); discount ``gamma`` while an episode goes on, 0 where it
    ended; at a truncated step (the time limit, not a terminal state) the reward also carries
    ``gamma * final_value``, the value of the episode's real final observation, so the return is
    bootstrapped there instead of cut to 0."""
    from ..objectives import bootstrap_truncated, episode_discounts
    rewards = batch["reward"][:-1]
    if reward_clip:
        rewards = rewards.clamp(-reward_clip, reward_clip)
    term, trunc = batch["terminated"][:-1], batch["truncated"][:-1]
    discounts = episode_discounts(term, trunc, gamma)
    return bootstrap_truncated(rewards, discounts, trunc, batch["final_value"][:-1], gamma)


def state_leaves(state) -> list[torch.Tensor]:
    return [x for x in pytree.tree_leaves(state) if isinstance(x, torch.Tensor)]


def map_state(state, fn: Callable[[torch.Tensor], torch.Tensor]):
    """Apply ``fn`` to every tensor of a recurrent state (None, a tensor, tuples/lists/dicts of them)."""
    return pytree.tree_map(lambda x: fn(x) if isinstance(x, torch.Tensor) else x, state)


def keep_state(state, keep: torch.Tensor):
    """Zero the state rows of environments whose episode just ended (``keep [E]`` False there)."""
    k = keep.to(torch.float32)
    return map_state(state, lambda x: x * k.view(-1, *([1] * (x.dim() - 1))).to(x.dtype))


def with_leaves(state, leaves: list[torch.Tensor]):
    flat, spec = pytree.tree_flatten(state)
    it = iter(leaves)
    return pytree.tree_unflatten([next(it) if isinstance(x, torch.Tensor) else x for x in flat], spec)


def sample_actions(logits: torch.Tensor, gen: torch.Generator | None, greedy: bool = False) -> torch.Tensor:
    """Actions [E] from masked logits [E, A] (masked actions have probability 0)."""
    if greedy:
        return logits.argmax(-1)
    probs = torch.softmax(logits.float(), -1)
    return torch.multinomial(probs, 1, generator=gen).squeeze(-1)


def time_major(obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """[E, ...] tensors -> [1, E, ...]."""
    return {k: v.unsqueeze(0) for k, v in obs.items()}


class AgentActor:
    """An agent (and, when distilling or shaping, the frozen teacher) acting in ``E`` environments:
    keeps both recurrent states, resets them where episodes end."""

    def __init__(self, agent, convert: Callable[[list], dict[str, torch.Tensor]], teacher=None,
                 gen: torch.Generator | None = None):
        self.agent, self.convert, self.teacher, self.gen = agent, convert, teacher, gen
        self.state = self.tstate = None
        self.n = 0

    def start(self, n: int) -> None:
        self.n = n
        self.state = self.agent.initial_state(n)
        self.tstate = self.teacher.initial_state(n) if self.teacher is not None else None

    @torch.no_grad()
    def step(self, obs_t: dict[str, torch.Tensor], greedy: bool = False):
        """(actions [E], logits [E, A], values [E], next agent state) for observations ``[E, ...]``."""
        out = self.agent(time_major(obs_t), self.state, None)
        if self.teacher is not None:
            self.tstate = self.teacher.step_state(time_major(obs_t), self.tstate)
        logits = out.logits[0]
        return sample_actions(logits, self.gen, greedy), logits, out.value[0], out.state

    @torch.no_grad()
    def values_of(self, obs: list, state, rows: list[int]) -> torch.Tensor:
        """The value of ``obs`` (final observations of truncated episodes) for environments ``rows``,
        continuing each from its own (post-step) state."""
        idx = torch.as_tensor(rows, dtype=torch.long)
        sub = map_state(state, lambda x: x.index_select(0, idx))
        return self.agent(time_major(self.convert(obs)), sub, None).value[0]

    def ended(self, state, done: torch.Tensor) -> None:
        self.state = keep_state(state, ~done)
        if self.tstate is not None:
            self.tstate = keep_state(self.tstate, ~done)

    # the evaluation chooser interface
    def choose(self, obs: list, starts: np.ndarray, sample: bool) -> np.ndarray:
        if self.state is None or self.n != len(obs):
            self.start(len(obs))
        if starts.any():
            self.ended(self.state, torch.as_tensor(starts))
        actions, _, _, state = self.step(self.convert(obs), greedy=not sample)
        self.state = state
        return actions.numpy()


class Unroller:
    """Writes unrolls of an :class:`AgentActor` in an :class:`EnvVector` into buffers."""

    def __init__(self, actor: AgentActor, envs: EnvVector, T: int):
        self.actor, self.envs, self.T = actor, envs, T
        self.obs_t: dict[str, torch.Tensor] = {}

    def start(self, segment: int) -> None:
        """New episodes in every environment (seeded by ``segment``) and fresh recurrent states."""
        self.obs_t = self.actor.convert(self.envs.reset(segment))
        self.actor.start(self.envs.n)

    def unroll(self, buf: dict[str, torch.Tensor]) -> list:
        """Fill ``buf`` ([T + 1, E, ...] tensors, see the module docstring); returns the episodes that
        finished during it."""
        actor, T = self.actor, self.T
        for i, x in enumerate(state_leaves(actor.state)):
            buf[f"state/{i}"].copy_(x)
        for i, x in enumerate(state_leaves(actor.tstate)):
            buf[f"teacher_state/{i}"].copy_(x)
        finished = []
        for t in range(T + 1):
            for k, v in self.obs_t.items():
                buf[k][t].copy_(v)
            if t == T:
                break
            actions, logits, values, state = actor.step(self.obs_t)
            res = self.envs.step(actions.numpy())
            final = torch.zeros(self.envs.n)
            if res.final_obs:
                rows = sorted(res.final_obs)
                final[rows] = actor.values_of([res.final_obs[i] for i in rows], state, rows)
            buf["action"][t] = actions
            buf["logits"][t] = logits
            buf["value"][t] = values
            buf["reward"][t] = torch.from_numpy(res.reward)
            buf["terminated"][t] = torch.from_numpy(res.terminated)
            buf["truncated"][t] = torch.from_numpy(res.truncated)
            buf["final_value"][t] = final
            actor.ended(state, torch.from_numpy(res.terminated | res.truncated))
            self.obs_t = actor.convert(res.obs)
            finished.extend(res.finished)
        for k in STEP_KEYS:
            buf[k][T].zero_()
        buf["logits"][T].zero_()
        with torch.no_grad():  # V(obs[T]) from the state the next unroll starts in: PPO's bootstrap
            buf["value"][T] = actor.agent(time_major(self.obs_t), actor.state, None).value[0]
        return finished


def buffer_specs(obs_t: dict[str, torch.Tensor], n_actions: int, state,
                 tstate) -> dict[str, tuple[tuple, Any]]:
    """{key: (shape after [T + 1, E] or, for states, the full shape, dtype)} of an unroll buffer."""
    specs: dict[str, tuple[tuple, Any]] = {k: (tuple(v.shape[1:]), v.dtype) for k, v in obs_t.items()}
    specs.update({k: ((), dt) for k, dt in STEP_KEYS.items()})
    specs["logits"] = ((n_actions,), torch.float32)
    for i, x in enumerate(state_leaves(state)):
        specs[f"state/{i}"] = (("state",) + tuple(x.shape), x.dtype)
    for i, x in enumerate(state_leaves(tstate)):
        specs[f"teacher_state/{i}"] = (("state",) + tuple(x.shape), x.dtype)
    return specs


def new_buffer(specs: dict, T: int, E: int, shared: bool = False) -> dict[str, torch.Tensor]:
    buf = {}
    for k, (shape, dt) in specs.items():
        full = tuple(shape[1:]) if shape[:1] == ("state",) else (T + 1, E, *shape)
        buf[k] = torch.zeros(full, dtype=dt)
        if shared:
            buf[k].share_memory_()
    return buf
