"""s-rectangular models (``rectangular="s"``) in finite horizons, training and the constrained
solvers.

References, independent of the core's s-rectangular machinery:

* every stage of ``solve(horizon=T)`` against the joint HiGHS LP of the s-rectangular update of
  each state (``tests/test_srect.py``'s ``update_lp``: nature's problem dualised, the policy a
  variable), run as a backward induction of its own; the stage's randomised policy attains the
  stage value against nature's primal LP (``inner_lp``);
* exact gradients against central finite differences of ``robust_return``; nature's kernel
  against a numpy linear solve of its policy's value; Monte-Carlo returns of episodes drawn from
  it against that value;
* the certificate ``upper`` against brute force over deterministic policies and SLSQP restarts
  over randomised ones (s-rectangular optima can be randomised), the best value re-evaluated
  as the fixed point of nature's LP in every state.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_srect import (
    CASES,
    A,
    S,
    allowed_mask,
    build,
    inner_lp,
    model_arrays,
    reference_reward,
    update_lp,
)

import rcmdp


def stage_data(r, v, s, gamma):
    """``(c, z)`` of state ``s`` against the next stage's value ``v``."""
    if r.ndim == 3:
        return np.zeros(A), r[s] + gamma * v[None, :]
    return r[s].copy(), np.broadcast_to(gamma * v, (A, S)).copy()


def softmax(t):
    e = np.exp(t - t.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


# -- finite horizons --------------------------------------------------------------------------


@pytest.mark.parametrize("gamma", [0.9, 1.0])
@pytest.mark.parametrize("ambiguity,sparse,support,trans", CASES)
def test_finite_horizon_is_backward_induction_over_stage_lps(ambiguity, sparse, support, trans,
                                                             gamma):  # fmt: skip
    P, r, kappa, w = model_arrays(13, transition_reward=trans)
    m = build(P, r, kappa, w, ambiguity, sparse=sparse, support=support).replace(gamma=gamma)
    r = reference_reward(P, r, sparse)
    allowed = allowed_mask(P, support, sparse)
    T = 4
    terminal = np.random.default_rng(2).normal(size=S) * 2
    fh = m.solve(horizon=T, terminal=terminal)
    assert fh.v.shape == (T + 1, S) and fh.policy.shape == (T, S, A)
    np.testing.assert_array_equal(fh.v[T], terminal)
    np.testing.assert_allclose(fh.policy.sum(axis=2), 1.0, atol=1e-12)
    assert np.all(fh.policy >= 0.0)
    ref = terminal
    for t in reversed(range(T)):
        nxt, stage = ref, np.empty(S)
        for s in range(S):
            c, z = stage_data(r, nxt, s, gamma)
            args = (P[s], allowed[s], kappa[s], ambiguity, w[s])
            stage[s] = update_lp(c, z, *args)
            # The stage's randomised policy attains the stage value against nature's LP.
            c_t, z_t = stage_data(r, fh.v[t + 1], s, gamma)
            got = inner_lp(fh.policy[t, s], c_t, z_t, *args)
            assert got == pytest.approx(fh.v[t, s], abs=1e-8), (t, s)
        np.testing.assert_allclose(fh.v[t], stage, atol=1e-8)
        ref = stage
        # One Bellman sweep of the next stage's value, and nature's greedy answer to it.
        tv, _ = m.bellman(fh.v[t + 1])
        np.testing.assert_array_equal(fh.v[t], tv)
        np.testing.assert_array_equal(fh.policy[t], m.worst_case(fh.v[t + 1])[1])


def test_finite_horizon_tends_to_the_discounted_solve_and_randomises():
    P, r, kappa, w = model_arrays(4)
    m = rcmdp.RCMDP(P, r, 0.9, np.full(S, 0.6), rectangular="s")
    fh = m.solve(horizon=400)
    sol = m.solve(tol=1e-12)
    np.testing.assert_allclose(fh.v[0], sol.v, atol=1e-10)
    np.testing.assert_allclose(fh.policy[0], sol.policy, atol=1e-7)
    assert np.any((fh.policy[0] > 1e-6).sum(axis=1) > 1)  # a randomised stage


def test_finite_horizon_zero_budget_is_the_nominal_one_hot_and_threads_agree():
    P, r, kappa, w = model_arrays(2)
    s0 = rcmdp.RCMDP(P, r, 1.0, 0.0, rectangular="s").solve(horizon=5)
    sa = rcmdp.RCMDP(P, r, 1.0, 0.0).solve(horizon=5)
    np.testing.assert_array_equal(s0.v, sa.v)
    np.testing.assert_array_equal(s0.policy, np.eye(A)[sa.policy])
    m = rcmdp.RCMDP(P, r, 0.95, kappa, ambiguity="linf", rectangular="s")
    one, two = m.solve(horizon=6, threads=1), m.solve(horizon=6, threads=2)
    np.testing.assert_array_equal(one.v, two.v)
    np.testing.assert_array_equal(one.policy, two.policy)
    zero = m.solve(horizon=0)
    assert zero.policy.shape == (0, S, A) and zero.v.shape == (1, S)
