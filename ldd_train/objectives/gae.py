"""Generalised advantage estimation (Schulman et al. 2016, "High-Dimensional Continuous Control
Using Generalized Advantage Estimation", eq. 16), for PPO, and the time-limit bootstrap both
learners use.

Tensors are ``[T, B]`` (time first), the unroll's steps in order. ``discounts[t]`` is the discount
of the transition from step t: ``gamma`` while the episode goes on, 0 where that step ends its
episode (terminal state, or truncation after ``bootstrap_truncated``):

    delta_t = r_t + discounts_t * V(x_{t+1}) - V(x_t)        (V(x_T) = bootstrap_value)
    A_t = delta_t + discounts_t * lam * A_{t+1}
    returns_t = A_t + V(x_t)

Truncation at a time limit is *not* terminal: the return after it is the value of the final
observation, not 0. The step after a truncated one belongs to the next episode, so the trace must
still be cut there. ``bootstrap_truncated`` does both in the inputs, so GAE and V-trace need no
special case: ``r_t += gamma * V(final observation of the episode)`` and ``discounts_t = 0`` at a
truncated step. (The environments auto-reset, so the loop evaluates the final observation when the
time limit hits and passes its value as ``final_values``; log the raw rewards, not the folded ones.)
"""
from __future__ import annotations

from typing import NamedTuple

import torch


class GAEReturns(NamedTuple):
    advantages: torch.Tensor  # [T, B]
    returns: torch.Tensor     # [T, B] value targets: advantages + values


def episode_discounts(terminated: torch.Tensor, truncated: torch.Tensor | None, gamma: float) -> torch.Tensor:
    """``gamma`` where the step's transition continues its episode, 0 where it ends it (terminated or
    truncated), as float ``[T, B]``."""
    end = terminated.bool() if truncated is None else (terminated.bool() | truncated.bool())
    return (~end).float() * gamma


@torch.no_grad()
def bootstrap_truncated(rewards: torch.Tensor, discounts: torch.Tensor, truncated: torch.Tensor,
                        final_values: torch.Tensor, gamma: float) -> tuple[torch.Tensor, torch.Tensor]:
    """(rewards, discounts) with the time-limit bootstrap folded in: at truncated steps (not
    terminal), ``reward + gamma * final_values`` and discount 0; elsewhere unchanged.

    ``final_values [T, B]``: the value of the episode's final observation at truncated steps (any
    finite number elsewhere; it is ignored there)."""
    trunc = truncated.bool()
    rewards = torch.where(trunc, rewards + gamma * final_values.to(rewards.dtype), rewards)
    discounts = torch.where(trunc, torch.zeros_like(discounts), discounts)
    return rewards, discounts


@torch.no_grad()
def gae(rewards: torch.Tensor, values: torch.Tensor, bootstrap_value: torch.Tensor, discounts: torch.Tensor,
        lam: float = 0.95) -> GAEReturns:
    """GAE(lambda) advantages and returns. rewards, values, discounts ``[T, B]``; bootstrap_value
    ``[B]`` (the value of the observation after the last step; multiplied by the last discount,
    so anything finite works when the unroll ends an episode)."""
    if not (rewards.shape == values.shape == discounts.shape):
        raise ValueError(f"gae: rewards {tuple(rewards.shape)}, values {tuple(values.shape)} and discounts "
                         f"{tuple(discounts.shape)} must all be [T, B]")
    if bootstrap_value.shape != values.shape[1:]:
        raise ValueError(f"gae: bootstrap_value has shape {tuple(bootstrap_value.shape)}, "
                         f"expected {tuple(values.shape[1:])} ([B])")
    next_values = torch.cat([values[1:], bootstrap_value.unsqueeze(0)], 0)
    deltas = rewards + discounts * next_values - values
    adv = torch.empty_like(values)
    acc = torch.zeros_like(bootstrap_value)
    for t in range(values.shape[0] - 1, -1, -1):
        acc = deltas[t] + discounts[t] * lam * acc
        adv[t] = acc
    return GAEReturns(adv, adv + values)
