"""Objectives: small functions returning named terms; loops sum the losses with config weights.

``dynamics``: next-observation prediction (pretraining). ``vtrace`` (IMPALA) and ``gae`` (PPO): RL
targets on ``[T, B]`` tensors. ``policy``: actor-critic and PPO losses. ``distillation``: LDD's
distillation term and the teacher-based reward shaping.
"""
from . import vtrace
from .distillation import distillation_loss, prediction_mismatch, shaped_reward
from .dynamics import dynamics_terms, valid_transitions
from .gae import GAEReturns, bootstrap_truncated, episode_discounts, gae
from .policy import (
                     LossTerms,
                     PPOPolicyTerms,
                     baseline_loss,
                     entropy_loss,
                     policy_gradient_loss,
                     ppo_policy_loss,
                     ppo_value_loss,
)
from .vtrace import VTraceFromLogitsReturns, VTraceReturns, action_log_probs

__all__ = [
                     "GAEReturns",
                     "LossTerms",
                     "PPOPolicyTerms",
                     "VTraceFromLogitsReturns",
                     "VTraceReturns",
                     "action_log_probs",
                     "baseline_loss",
                     "bootstrap_truncated",
                     "distillation_loss",
                     "dynamics_terms",
                     "entropy_loss",
                     "episode_discounts",
                     "gae",
                     "policy_gradient_loss",
                     "ppo_policy_loss",
                     "ppo_value_loss",
                     "prediction_mismatch",
                     "shaped_reward",
                     "valid_transitions",
                     "vtrace",
]
