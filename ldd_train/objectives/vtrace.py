"""V-trace off-policy value targets and policy-gradient advantages.

From Espeholt et al. 2018, "IMPALA: Scalable Distributed Deep-RL with Importance Weighted
Actor-Learner Architectures" (ICML), section 4.1, eq. (1) and the policy-gradient advantage of
section 4.2. For an unroll of ``T`` steps with behaviour policy ``mu`` and target policy ``pi``:

    rho_t = min(rho_bar, pi(a_t|x_t) / mu(a_t|x_t)),   c_i = min(c_bar, pi(a_i|x_i) / mu(a_i|x_i))
    delta_t = rho_t * (r_t + gamma_t * V(x_{t+1}) - V(x_t))
    v_s = V(x_s) + sum_{t=s}^{T-1} (prod_{i=s}^{t-1} gamma_i c_i) * delta_t
    A_s = min(pg_rho_bar, pi/mu at s) * (r_s + gamma_s * v_{s+1} - V(x_s))

with ``V(x_T)`` = ``bootstrap_value`` and ``v_T`` = ``bootstrap_value``. ``gamma_t`` (``discounts``) is
the discount of the transition from step t; it is 0 where that transition ends an episode, which
cuts every sum at the episode boundary. Computed backwards in O(T) by
``v_s - V(x_s) = delta_s + gamma_s c_s (v_{s+1} - V(x_{s+1}))``.

Everything is ``[T, B]`` (time first). Targets carry no gradient: they are computed under
``torch.no_grad()`` and the loop regresses onto / weights by them.

Time-limit truncation: V-trace knows only discounts. A loop whose episode is cut by a time limit
(not a terminal state) folds the value of the final observation into that step's reward and sets
its discount to 0 (``ldd_train.objectives.gae.bootstrap_truncated`` does this, for both learners).
"""
from __future__ import annotations

from typing import NamedTuple

import torch
from torch.nn import functional as F


class VTraceReturns(NamedTuple):
    vs: torch.Tensor              # [T, B] value targets v_s
    pg_advantages: torch.Tensor   # [T, B] advantages for the policy gradient


class VTraceFromLogitsReturns(NamedTuple):
    vs: torch.Tensor
    pg_advantages: torch.Tensor
    log_rhos: torch.Tensor                    # [T, B] log pi(a|x) - log mu(a|x), no gradient
    behaviour_action_log_probs: torch.Tensor  # [T, B] log mu(a|x)
    target_action_log_probs: torch.Tensor     # [T, B] log pi(a|x), WITH gradient (for the PG loss)


def action_log_probs(logits: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """log softmax(logits)[action]: logits [T, B, A], actions [T, B] -> [T, B]."""
    return F.log_softmax(logits, dim=-1).gather(-1, actions.long().unsqueeze(-1)).squeeze(-1)


def _check(name: str, x: torch.Tensor, shape: torch.Size) -> None:
    if x.shape != shape:
        raise ValueError(f"v-trace: {name} has shape {tuple(x.shape)}, expected {tuple(shape)} ([T, B])")


@torch.no_grad()
def from_importance_weights(log_rhos: torch.Tensor, discounts: torch.Tensor, rewards: torch.Tensor,
                            values: torch.Tensor, bootstrap_value: torch.Tensor,
                            clip_rho_threshold: float | None = 1.0, clip_pg_rho_threshold: float | None = 1.0,
                            clip_c_threshold: float | None = 1.0) -> VTraceReturns:
    """V-trace targets from log importance weights.

    log_rhos, discounts, rewards, values: ``[T, B]``; bootstrap_value: ``[B]`` (the value of the
    observation after the last step). ``clip_rho_threshold`` is rho-bar, ``clip_pg_rho_threshold``
    the clip of the weight in the policy-gradient advantage, ``clip_c_threshold`` c-bar (the
    paper fixes it at 1); None means no clipping.
    """
    _check("values", values, log_rhos.shape)
    _check("rewards", rewards, log_rhos.shape)
    _check("discounts", discounts, log_rhos.shape)
    if bootstrap_value.shape != log_rhos.shape[1:]:
        raise ValueError(f"v-trace: bootstrap_value has shape {tuple(bootstrap_value.shape)}, "
                         f"expected {tuple(log_rhos.shape[1:])} ([B])")
    rhos = torch.exp(log_rhos)
    clipped_rhos = rhos if clip_rho_threshold is None else rhos.clamp(max=clip_rho_threshold)
    cs = rhos if clip_c_threshold is None else rhos.clamp(max=clip_c_threshold)
    next_values = torch.cat([values[1:], bootstrap_value.unsqueeze(0)], 0)
    deltas = clipped_rhos * (rewards + discounts * next_values - values)

    acc = torch.zeros_like(bootstrap_value)
    vs_minus_v = torch.empty_like(values)
    for t in range(values.shape[0] - 1, -1, -1):
        acc = deltas[t] + discounts[t] * cs[t] * acc
        vs_minus_v[t] = acc
    vs = vs_minus_v + values

    next_vs = torch.cat([vs[1:], bootstrap_value.unsqueeze(0)], 0)
    pg_rhos = rhos if clip_pg_rho_threshold is None else rhos.clamp(max=clip_pg_rho_threshold)
    pg_advantages = pg_rhos * (rewards + discounts * next_vs - values)
    return VTraceReturns(vs, pg_advantages)


def from_logits(behaviour_logits: torch.Tensor, target_logits: torch.Tensor, actions: torch.Tensor,
                discounts: torch.Tensor, rewards: torch.Tensor, values: torch.Tensor,
                bootstrap_value: torch.Tensor, clip_rho_threshold: float | None = 1.0,
                clip_pg_rho_threshold: float | None = 1.0,
                clip_c_threshold: float | None = 1.0) -> VTraceFromLogitsReturns:
    """V-trace from the behaviour (actor) and target (learner) policies' logits ``[T, B, A]`` and the
    actions taken ``[T, B]``. Invalid actions should be masked with a large negative *finite* logit
    in both (as ``Agent`` does), so the importance weights of valid actions stay finite.

    The returned ``target_action_log_probs`` keep their gradient (the loop's policy-gradient loss can
    use them); everything else is detached.
    """
    if behaviour_logits.shape != target_logits.shape:
        raise ValueError(f"v-trace: behaviour logits {tuple(behaviour_logits.shape)} and target logits "
                         f"{tuple(target_logits.shape)} differ")
    target_lp = action_log_probs(target_logits, actions)
    with torch.no_grad():
        behaviour_lp = action_log_probs(behaviour_logits, actions)
        log_rhos = target_lp.detach() - behaviour_lp
    ret = from_importance_weights(log_rhos, discounts, rewards, values.detach(), bootstrap_value.detach(),
                                  clip_rho_threshold, clip_pg_rho_threshold, clip_c_threshold)
    return VTraceFromLogitsReturns(ret.vs, ret.pg_advantages, log_rhos, behaviour_lp, target_lp)
