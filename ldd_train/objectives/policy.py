"""Actor-critic losses: policy gradient, baseline (value), entropy, and PPO's clipped surrogate.

Each function takes ``[T, B]`` (or ``[T, B, A]`` logits) tensors and returns a scalar to minimise,
reduced by ``reduction``: "mean" over steps (default) or "sum" (TorchBeast's convention, which its
learning rates assume: a summed loss is ``T * B`` times a mean one). ``mask`` (bool ``[T, B]``, when
given) keeps only real steps. Advantages and targets are treated as constants (detached).

The loop weights and adds them (``LossTerms.total``): the paper's objective is
``-J_pi + a_V J_V + a_d J_d`` plus the entropy bonus, i.e.
``policy + baseline_cost * baseline + entropy_cost * entropy + alpha_d * distill``, where ``entropy`` here
is the *negative* entropy (minimising it spreads the policy).
"""
from __future__ import annotations

from typing import NamedTuple

import torch
from torch.nn import functional as F


def _reduce(x: torch.Tensor, reduction: str, mask: torch.Tensor | None) -> torch.Tensor:
    if mask is not None:
        x = x * mask.to(x.dtype)
    if reduction == "sum":
        return x.sum()
    if reduction == "mean":
        return x.sum() / (mask.sum().clamp(min=1) if mask is not None else x.numel())
    raise ValueError(f"reduction must be 'mean' or 'sum', not {reduction!r}")


def policy_gradient_loss(logits: torch.Tensor, actions: torch.Tensor, advantages: torch.Tensor,
                         reduction: str = "mean", mask: torch.Tensor | None = None) -> torch.Tensor:
    """``-log pi(a_t|x_t) * A_t``: logits [T, B, A], actions [T, B], advantages [T, B]."""
    logp = F.log_softmax(logits, -1).gather(-1, actions.long().unsqueeze(-1)).squeeze(-1)
    return _reduce(-logp * advantages.detach(), reduction, mask)


def baseline_loss(values: torch.Tensor, targets: torch.Tensor, reduction: str = "mean",
                  mask: torch.Tensor | None = None) -> torch.Tensor:
    """``0.5 * (target - V)^2``: values, targets [T, B]."""
    return _reduce(0.5 * (targets.detach() - values) ** 2, reduction, mask)


def entropy_loss(logits: torch.Tensor, reduction: str = "mean",
                 mask: torch.Tensor | None = None) -> torch.Tensor:
    """Negative entropy ``sum_a pi(a) log pi(a)`` of each step's policy (logits [T, B, A]). Actions
    masked with a large negative finite logit get probability 0 and add nothing."""
    logp = F.log_softmax(logits, -1)
    return _reduce((logp.exp() * logp).sum(-1), reduction, mask)


class PPOPolicyTerms(NamedTuple):
    loss: torch.Tensor        # clipped surrogate, to minimise
    clip_fraction: torch.Tensor  # share of steps whose ratio left [1 - clip, 1 + clip] (no gradient)
    approx_kl: torch.Tensor   # E[(r - 1) - log r], the low-variance KL(old || new) estimate (no gradient)


def ppo_policy_loss(log_probs: torch.Tensor, old_log_probs: torch.Tensor, advantages: torch.Tensor,
                    clip: float = 0.2, reduction: str = "mean",
                    mask: torch.Tensor | None = None) -> PPOPolicyTerms:
    """PPO's clipped surrogate (Schulman et al. 2017, eq. 7), negated:
    ``-min(r A, clip(r, 1 - clip, 1 + clip) A)`` with ``r = exp(log_probs - old_log_probs)``.
    log_probs [N] or [T, B] (with gradient), old_log_probs and advantages the same shape."""
    log_ratio = log_probs - old_log_probs.detach()
    ratio = log_ratio.exp()
    adv = advantages.detach()
    surrogate = torch.min(ratio * adv, ratio.clamp(1 - clip, 1 + clip) * adv)
    with torch.no_grad():
        clipped = ((ratio - 1).abs() > clip).float()
        kl = (ratio - 1) - log_ratio
        stats = (_reduce(clipped, "mean", mask), _reduce(kl, "mean", mask))
    return PPOPolicyTerms(_reduce(-surrogate, reduction, mask), *stats)


def ppo_value_loss(values: torch.Tensor, old_values: torch.Tensor, returns: torch.Tensor,
                   clip: float | None = None, reduction: str = "mean",
                   mask: torch.Tensor | None = None) -> torch.Tensor:
    """``0.5 * (V - R)^2``; with ``clip``, PPO's pessimistic clipped form
    ``0.5 * max((V - R)^2, (V_old + clip(V - V_old, -clip, clip) - R)^2)``."""
    returns = returns.detach()
    err = (values - returns) ** 2
    if clip is not None:
        old = old_values.detach()
        clipped = old + (values - old).clamp(-clip, clip)
        err = torch.max(err, (clipped - returns) ** 2)
    return _reduce(0.5 * err, reduction, mask)


class LossTerms(NamedTuple):
    """The named terms a learner step logs; ``total`` weights and adds them."""
    policy: torch.Tensor
    baseline: torch.Tensor
    entropy: torch.Tensor     # negative entropy
    distill: torch.Tensor

    def total(self, baseline_cost: float, entropy_cost: float, distill_cost: float) -> torch.Tensor:
        return (self.policy + baseline_cost * self.baseline + entropy_cost * self.entropy
                + distill_cost * self.distill)

    def as_floats(self) -> dict[str, float]:
        return {k: float(v.detach()) for k, v in self._asdict().items()}
