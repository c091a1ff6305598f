"""V-trace against a direct O(T^2) implementation of the IMPALA paper's definition (eq. 1)."""
from __future__ import annotations

import pytest
import torch

from ldd_train.objectives import vtrace


def reference(log_rhos, discounts, rewards, values, bootstrap, rho_bar, pg_rho_bar, c_bar=1.0):
    """v_s = V(x_s) + sum_{t=s}^{T-1} (prod_{i=s}^{t-1} gamma_i c_i) delta_t, term by term, in float64."""
    lr, d, r, v, b = (x.double() for x in (log_rhos, discounts, rewards, values, bootstrap))
    T, B = lr.shape
    rhos = lr.exp()

    def clip(x, m):
        return x if m is None else x.clamp(max=m)

    rho, c, pg = clip(rhos, rho_bar), clip(rhos, c_bar), clip(rhos, pg_rho_bar)
    V = torch.cat([v, b[None]])
    vs = torch.zeros(T + 1, B, dtype=torch.float64)
    vs[T] = b
    for s in range(T):
        total = V[s].clone()
        for t in range(s, T):
            weight = torch.ones(B, dtype=torch.float64)
            for i in range(s, t):
                weight = weight * d[i] * c[i]
            total = total + weight * rho[t] * (r[t] + d[t] * V[t + 1] - V[t])
        vs[s] = total
    adv = pg * (r + d * vs[1:] - v)
    return vs[:T], adv


def random_inputs(T, B, seed, end_prob=0.2, gamma=0.9):
    g = torch.Generator().manual_seed(seed)
    log_rhos = torch.randn(T, B, generator=g)          # weights well above and below the clips
    ends = torch.rand(T, B, generator=g) < end_prob    # episode ends inside the unroll
    discounts = gamma * (~ends).float()
    rewards = torch.randn(T, B, generator=g)
    values = torch.randn(T, B, generator=g)
    bootstrap = torch.randn(B, generator=g)
    return log_rhos, discounts, rewards, values, bootstrap


@pytest.mark.parametrize("T,B", [(1, 1), (5, 3), (17, 4), (40, 2)])
@pytest.mark.parametrize("rho_bar,pg_rho_bar", [(1.0, 1.0), (0.5, 2.0), (3.7, 0.8), (None, None)])
def test_matches_the_papers_definition(T, B, rho_bar, pg_rho_bar):
    inputs = random_inputs(T, B, seed=T * 100 + B)
    assert (inputs[1] == 0).any() or T < 5, "the test should cover episode ends"
    got = vtrace.from_importance_weights(*inputs, clip_rho_threshold=rho_bar,
                                         clip_pg_rho_threshold=pg_rho_bar)
    want_vs, want_adv = reference(*inputs, rho_bar, pg_rho_bar)
    assert isinstance(got, vtrace.VTraceReturns)
    assert got.vs.shape == got.pg_advantages.shape == (T, B)
    torch.testing.assert_close(got.vs.double(), want_vs, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(got.pg_advantages.double(), want_adv, atol=1e-5, rtol=1e-5)


def test_c_bar_is_a_separate_clip():
    inputs = random_inputs(9, 3, seed=3)
    got = vtrace.from_importance_weights(*inputs, clip_rho_threshold=1.0, clip_c_threshold=0.6)
    want_vs, _ = reference(*inputs, 1.0, 1.0, c_bar=0.6)
    torch.testing.assert_close(got.vs.double(), want_vs, atol=1e-5, rtol=1e-5)


def test_on_policy_it_is_the_n_step_return():
    T, B = 12, 5
    _, discounts, rewards, values, bootstrap = random_inputs(T, B, seed=7)
    got = vtrace.from_importance_weights(torch.zeros(T, B), discounts, rewards, values, bootstrap)
    for s in range(T):  # sum of discounted rewards to the end of the unroll, then the bootstrap value
        ret, weight = torch.zeros(B), torch.ones(B)
        for t in range(s, T):
            ret = ret + weight * rewards[t]
            weight = weight * discounts[t]
        ret = ret + weight * bootstrap
        torch.testing.assert_close(got.vs[s], ret, atol=1e-5, rtol=1e-5)
    next_vs = torch.cat([got.vs[1:], bootstrap[None]])
    torch.testing.assert_close(got.pg_advantages, rewards + discounts * next_vs - values,
                               atol=1e-5, rtol=1e-5)


def test_an_episode_end_cuts_the_return():
    # the step after an end belongs to another episode: its rewards never reach the earlier steps
    T, B = 6, 1
    rewards = torch.zeros(T, B)
    rewards[4] = 100.0
    discounts = torch.ones(T, B)
    discounts[2] = 0.0
    got = vtrace.from_importance_weights(torch.zeros(T, B), discounts, rewards, torch.zeros(T, B),
                                         torch.zeros(B))
    assert got.vs[:3].abs().max() == 0 and (got.vs[3:5] == 100).all()


def test_from_logits_weights_and_gradients():
    T, B, A = 7, 3, 4
    g = torch.Generator().manual_seed(1)
    behaviour = torch.randn(T, B, A, generator=g)
    target = torch.randn(T, B, A, generator=g, requires_grad=True)
    actions = torch.randint(0, A, (T, B), generator=g)
    _, discounts, rewards, values, bootstrap = random_inputs(T, B, seed=2)
    out = vtrace.from_logits(behaviour, target, actions, discounts, rewards, values, bootstrap)

    def lp(x):
        return torch.log_softmax(x, -1).gather(-1, actions[..., None])[..., 0]

    torch.testing.assert_close(out.log_rhos, (lp(target) - lp(behaviour)).detach())
    torch.testing.assert_close(out.behaviour_action_log_probs, lp(behaviour))
    plain = vtrace.from_importance_weights(out.log_rhos, discounts, rewards, values, bootstrap)
    torch.testing.assert_close(out.vs, plain.vs)
    torch.testing.assert_close(out.pg_advantages, plain.pg_advantages)
    assert not out.vs.requires_grad and not out.pg_advantages.requires_grad and not out.log_rhos.requires_grad
    assert out.target_action_log_probs.requires_grad  # the policy-gradient loss uses it


def test_shapes_are_checked():
    log_rhos, discounts, rewards, values, bootstrap = random_inputs(4, 2, seed=0)
    with pytest.raises(ValueError, match="bootstrap_value"):
        vtrace.from_importance_weights(log_rhos, discounts, rewards, values, bootstrap[:1])
    with pytest.raises(ValueError, match="values"):
        vtrace.from_importance_weights(log_rhos, discounts, rewards, values[:3], bootstrap)
