"""GAE against brute force, the time-limit bootstrap, the actor-critic losses, distillation and reward
shaping."""
from __future__ import annotations

import pytest
import torch

from ldd_train.objectives import (
    LossTerms,
    baseline_loss,
    bootstrap_truncated,
    distillation_loss,
    entropy_loss,
    episode_discounts,
    gae,
    policy_gradient_loss,
    ppo_policy_loss,
    ppo_value_loss,
    prediction_mismatch,
    shaped_reward,
)


def brute_force_gae(rewards, values, bootstrap, discounts, lam):
    """A_t = sum_k (prod_{i<k} lam * d_{t+i}) delta_{t+k}, term by term."""
    T, B = rewards.shape
    nxt = torch.cat([values[1:], bootstrap[None]]).double()
    delta = rewards.double() + discounts.double() * nxt - values.double()
    adv = torch.zeros(T, B, dtype=torch.float64)
    for t in range(T):
        w = torch.ones(B, dtype=torch.float64)
        for k in range(t, T):
            adv[t] += w * delta[k]
            w = w * lam * discounts[k].double()
    return adv


@pytest.mark.parametrize("T,B,lam", [(1, 2, 0.95), (8, 3, 0.95), (25, 4, 0.5), (10, 2, 1.0), (10, 2, 0.0)])
def test_gae_equals_brute_force(T, B, lam):
    g = torch.Generator().manual_seed(T + B)
    rewards, values = torch.randn(T, B, generator=g), torch.randn(T, B, generator=g)
    bootstrap = torch.randn(B, generator=g)
    discounts = episode_discounts(torch.rand(T, B, generator=g) < 0.2, None, 0.99)
    out = gae(rewards, values, bootstrap, discounts, lam)
    want = brute_force_gae(rewards, values, bootstrap, discounts, lam)
    torch.testing.assert_close(out.advantages.double(), want, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(out.returns, out.advantages + values)


def test_gae_lambda_one_is_the_discounted_return():
    T, B = 6, 2
    g = torch.Generator().manual_seed(0)
    rewards, values = torch.randn(T, B, generator=g), torch.randn(T, B, generator=g)
    bootstrap = torch.randn(B, generator=g)
    discounts = torch.full((T, B), 0.9)
    ret = gae(rewards, values, bootstrap, discounts, 1.0).returns
    want = bootstrap.clone()
    for t in range(T - 1, -1, -1):
        want = rewards[t] + 0.9 * want
        torch.testing.assert_close(ret[t], want, atol=1e-5, rtol=1e-5)


def test_truncation_bootstraps_from_the_final_value_and_terminal_does_not():
    # one lane: steps 0-2 are an episode cut by the time limit at step 2, steps 3-4 the next episode,
    # terminal at step 4. Value 0 everywhere except the truncated episode's final observation (5.0).
    gamma, T = 0.9, 5
    rewards = torch.tensor([[1.0], [1.0], [1.0], [2.0], [3.0]])
    values = torch.zeros(T, 1)
    terminated = torch.tensor([[0], [0], [0], [0], [1]], dtype=torch.bool)
    truncated = torch.tensor([[0], [0], [1], [0], [0]], dtype=torch.bool)
    final_values = torch.zeros(T, 1)
    final_values[2] = 5.0
    discounts = episode_discounts(terminated, None, gamma)
    r, d = bootstrap_truncated(rewards, discounts, truncated, final_values, gamma)
    assert d[2].item() == 0 and d[0].item() == pytest.approx(gamma)
    assert r[2].item() == pytest.approx(1 + gamma * 5)
    ret = gae(r, values, torch.tensor([123.0]), d, 1.0).returns[:, 0]
    want = [1 + gamma * (1 + gamma * (1 + gamma * 5)), 1 + gamma * (1 + gamma * 5), 1 + gamma * 5,
            2 + gamma * 3, 3]  # the episode after the cut starts from scratch; terminal ignores bootstrap
    torch.testing.assert_close(ret, torch.tensor(want), atol=1e-5, rtol=1e-5)
    # folded the same way, V-trace on-policy gives the same targets
    from ldd_train.objectives import vtrace
    vs = vtrace.from_importance_weights(torch.zeros(T, 1), d, r, values, torch.tensor([123.0])).vs[:, 0]
    torch.testing.assert_close(vs, torch.tensor(want), atol=1e-5, rtol=1e-5)
    # treating the cut as terminal would lose the final value
    assert episode_discounts(terminated, truncated, gamma)[2].item() == 0


def test_actor_critic_losses_by_hand():
    logits = torch.tensor([[[0.0, 1.0, -1e9]], [[2.0, 0.0, 0.0]]], requires_grad=True)   # [T=2, B=1, A=3]
    actions = torch.tensor([[1], [0]])
    adv = torch.tensor([[2.0], [-1.0]])
    lp = torch.log_softmax(logits.detach(), -1)
    pg = policy_gradient_loss(logits, actions, adv)
    assert pg.item() == pytest.approx(-(lp[0, 0, 1] * 2 + lp[1, 0, 0] * -1).item() / 2, rel=1e-6)
    pg_sum = policy_gradient_loss(logits, actions, adv, reduction="sum")
    assert pg_sum.item() == pytest.approx(2 * pg.item(), rel=1e-6)
    p = lp.exp()
    ent = entropy_loss(logits)
    assert torch.isfinite(ent)
    assert ent.item() == pytest.approx(((p * lp).nan_to_num().sum(-1)).mean().item(), rel=1e-6)
    ent.backward()
    assert torch.isfinite(logits.grad).all() and logits.grad[0, 0, 2] == 0   # masked action: no gradient
    v = torch.tensor([[1.0], [0.0]], requires_grad=True)
    assert baseline_loss(v, torch.tensor([[3.0], [1.0]])).item() == pytest.approx(0.5 * (4 + 1) / 2)
    mask = torch.tensor([[True], [False]])
    assert baseline_loss(v, torch.tensor([[3.0], [1.0]]), mask=mask).item() == pytest.approx(0.5 * 4)


def test_ppo_clipped_surrogate():
    old = torch.log(torch.tensor([0.5, 0.5, 0.5, 0.5]))
    new = torch.log(torch.tensor([0.75, 0.75, 0.25, 0.55])).requires_grad_()   # ratios 1.5, 1.5, 0.5, 1.1
    adv = torch.tensor([1.0, -1.0, 1.0, 1.0])
    out = ppo_policy_loss(new, old, adv, clip=0.2)
    # min(r A, clip(r) A): 1.2 (clipped), -1.5 (unclipped: pessimistic), 0.5, 1.1
    assert out.loss.item() == pytest.approx(-(1.2 - 1.5 + 0.5 + 1.1) / 4, rel=1e-5)
    assert out.clip_fraction.item() == pytest.approx(0.75)
    out.loss.backward()
    assert new.grad[0] == 0 and new.grad[1] != 0   # the clipped-and-better step gets no gradient
    v, old_v, ret = torch.tensor([2.0, 0.0]), torch.tensor([0.0, 0.0]), torch.tensor([3.0, 0.5])
    assert ppo_value_loss(v, old_v, ret).item() == pytest.approx(0.5 * (1 + 0.25) / 2)
    # clipped: V moves at most 0.5 from V_old, so the first step's error counts as max(1, 2.5^2)
    assert ppo_value_loss(v, old_v, ret, clip=0.5).item() == pytest.approx(0.5 * (6.25 + 0.25) / 2)


def test_loss_terms_total():
    t = LossTerms(torch.tensor(1.0), torch.tensor(2.0), torch.tensor(-3.0), torch.tensor(4.0))
    assert t.total(0.5, 0.05, 0.01).item() == pytest.approx(1 + 1 - 0.15 + 0.04)
    assert t.as_floats() == {"policy": 1.0, "baseline": 2.0, "entropy": -3.0, "distill": 4.0}


def test_distillation_kinds_and_steps():
    s = torch.zeros(3, 2, 4)
    te = torch.zeros(3, 2, 4)
    te[0, 0] = torch.tensor([3.0, 4.0, 0.0, 0.0])    # distance 5, squared error 25 over 4 elements
    te[2, 1, 0] = 2.0                                # distance 2, squared error 4
    assert distillation_loss(s, te, "mse").item() == pytest.approx((25 + 4) / 24)
    assert distillation_loss(s, te, "l2").item() == pytest.approx((5 + 2) / 6)
    assert distillation_loss(s, te, "mse", steps="first").item() == pytest.approx(25 / 8)
    assert distillation_loss(s, te, "l2", steps="first").item() == pytest.approx(5 / 2)
    st = s.clone().requires_grad_()
    distillation_loss(st, st.detach().clone(), "l2").backward()    # zero distance: gradient 0, not NaN
    assert torch.isfinite(st.grad).all()
    te_grad = te.clone().requires_grad_()
    distillation_loss(st, te_grad).backward()
    assert te_grad.grad is None                      # the teacher's side is a constant
    with pytest.raises(ValueError, match="kind"):
        distillation_loss(s, te, "cosine")
    with pytest.raises(ValueError, match="rep size"):
        distillation_loss(s, te[..., :3])


def test_reward_shaping_on_a_hand_made_transition():
    # a 2x3 grid; the teacher predicts a move the agent did not make: 2 of 6 cells wrong
    real_next = torch.tensor([[0, 2, 0], [1, 1, 1]])
    predicted = torch.tensor([[0, 0, 2], [1, 1, 1]])
    logits = torch.nn.functional.one_hot(predicted, 4).float() * 3.0
    reward, beta = torch.tensor([[0.5]]), 0.1
    expected = 0.5 - beta * (2 / 6)
    for pred in (predicted, logits):
        got = shaped_reward(reward, pred[None, None], real_next[None, None], beta)
        assert got.shape == (1, 1) and got.item() == pytest.approx(expected)
    assert prediction_mismatch(real_next[None, None], real_next[None, None]).item() == 0
    kept = shaped_reward(reward, predicted[None, None], real_next[None, None], beta,
                         valid=torch.tensor([[False]]))
    assert kept.item() == 0.5
