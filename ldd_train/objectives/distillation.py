"""LDD's two uses of the frozen teacher during RL: representation distillation and reward shaping.

Distillation (paper section 3.3): ``J_d = |f_teacher(s_t) - f_rep(s_t)|`` on the states the learner
meets. ``kind="l2"`` is that, the Euclidean distance per step averaged over steps; ``kind="mse"`` is
what the upstream code optimised, the mean squared error over all elements. ``steps="all"``
distils every step of every unroll (this toolkit's default); ``steps="first"`` only step 0 of each
unroll, as upstream's RTFM code did (``aux_loss[0]``). The teacher's representation is a constant:
it is detached here, whatever the caller passes.

Reward shaping (the paper's "reward" baseline): ``r - beta * m``, where ``m`` is the fraction of
cells of the next observation that the teacher predicted wrongly (0 = it foresaw the transition).
"""
from __future__ import annotations

import torch

KINDS = ("mse", "l2")
STEPS = ("all", "first")


def distillation_loss(rep_student: torch.Tensor, rep_teacher: torch.Tensor, kind: str = "mse",
                      steps: str = "all", mask: torch.Tensor | None = None) -> torch.Tensor:
    """Scalar distance between student and teacher representations ``[T, B, D]``.

    ``mask`` (bool ``[T, B]``, optional): steps that count (e.g. not padding)."""
    if kind not in KINDS:
        raise ValueError(f"distillation kind must be one of {KINDS}, not {kind!r}")
    if steps not in STEPS:
        raise ValueError(f"distillation steps must be one of {STEPS}, not {steps!r}")
    if rep_student.shape != rep_teacher.shape:
        raise ValueError(f"distillation: student rep {tuple(rep_student.shape)} and teacher rep "
                         f"{tuple(rep_teacher.shape)} differ (the student must have the teacher's rep size)")
    diff = rep_student - rep_teacher.detach()
    if steps == "first":
        diff = diff[:1]
        mask = mask[:1] if mask is not None else None
    if kind == "mse":
        per_step = diff.pow(2).mean(-1)            # mean over D; the mean over steps follows
    else:
        per_step = torch.linalg.vector_norm(diff, dim=-1)  # its gradient at 0 is 0, not NaN
    if mask is None:
        return per_step.mean()
    m = mask.to(per_step.dtype)
    return (per_step * m).sum() / m.sum().clamp(min=1)


def prediction_mismatch(prediction: torch.Tensor, real_next: torch.Tensor) -> torch.Tensor:
    """Fraction of cells where the predicted next observation differs from the real one.

    prediction: the teacher's logits ``[T, B, *cells, K]`` (floating; arg-max taken) or predicted ids
    ``[T, B, *cells]`` (integer); real_next: ids ``[T, B, *cells]`` -> ``[T, B]`` in [0, 1]."""
    ids = prediction.argmax(-1) if prediction.is_floating_point() else prediction
    if ids.shape != real_next.shape:
        raise ValueError(f"reward shaping: predicted cells {tuple(ids.shape)} and real next observation "
                         f"{tuple(real_next.shape)} differ")
    wrong = (ids.long() != real_next.long()).float()
    return wrong.flatten(2).mean(-1)


@torch.no_grad()
def shaped_reward(reward: torch.Tensor, prediction: torch.Tensor, real_next: torch.Tensor, beta: float,
                  valid: torch.Tensor | None = None) -> torch.Tensor:
    """``reward - beta * prediction_mismatch(prediction, real_next)`` ``[T, B]``.

    ``valid`` (bool ``[T, B]``, optional): where false the reward is left as it is, e.g. a step that
    ends its episode, whose "next observation" in an auto-resetting unroll is the next episode's first.
    """
    penalty = beta * prediction_mismatch(prediction, real_next)
    if valid is not None:
        penalty = penalty * valid.to(penalty.dtype)
    return reward - penalty.to(reward.dtype)
