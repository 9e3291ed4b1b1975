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

import itertools
import warnings

import numpy as np
import pytest
from scipy.optimize import minimize
from test_constrained import occupancy_lp_value
from test_srect import (
    CASES,
    NORMS,
    A,
    S,
    allowed_mask,
    build,
    dense,
    inner_lp,
    model_arrays,
    reference_reward,
    update_lp,
)

import rcmdp
from rcmdp.algorithms._common import nature_kernel
from rcmdp.algorithms.rcpg import discounted_returns
from rcmdp.certify import dual_bound
from rcmdp.sampler import Sampler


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


# -- gradients and training ---------------------------------------------------------------------


def with_constraint(m, seed):
    d = -np.random.default_rng(seed).random((S, A))
    return m.replace(d=d, beta=0.0)


@pytest.mark.parametrize("ambiguity,sparse,support,trans", CASES[::2])
def test_gradients_match_finite_differences_of_the_robust_return(ambiguity, sparse, support,
                                                                 trans):  # fmt: skip
    P, r, kappa, w = model_arrays(21, transition_reward=trans)
    m = with_constraint(build(P, r, kappa, w, ambiguity, sparse=sparse, support=support), 3)
    rng = np.random.default_rng(4)
    eps = 1e-6
    for reward, lam in [("r", 0.0), ("d", 0.0), ("lagrangian", 0.7)]:
        theta = rng.normal(size=(S, A))
        g = m.policy_gradient(softmax(theta), lam=lam, reward=reward, tol=1e-12)
        rho = m.robust_return(softmax(theta), lam=lam, reward=reward, tol=1e-13)
        assert g.value == pytest.approx(rho, abs=1e-9)
        for s, a in itertools.product(range(S), range(A)):
            tp, tm = theta.copy(), theta.copy()
            tp[s, a] += eps
            tm[s, a] -= eps
            fd = (m.robust_return(softmax(tp), lam=lam, reward=reward, tol=1e-13)
                  - m.robust_return(softmax(tm), lam=lam, reward=reward, tol=1e-13)) / (2 * eps)
            assert g.grad[s, a] == pytest.approx(fd, abs=2e-6), (reward, s, a)


@pytest.mark.parametrize("ambiguity", NORMS)
def test_sampled_kernel_is_natures_answer_to_the_policy(ambiguity):
    """The kernel the Monte-Carlo learners sample is nature's answer to the current policy: the
    policy's value on it (a numpy solve) is its robust value, it is the exact gradient's kernel,
    and episodes drawn from it return that value on average (not the value of nature's answer
    to the optimal policy of the same v, which differs)."""
    P, r, kappa, w = model_arrays(5)
    m = build(P, r, np.full(S, 0.8), w, ambiguity, sparse=False, support="simplex")
    gamma = m.gamma
    pi = softmax(np.random.default_rng(8).normal(size=(S, A)) * 1.5)
    v = m.evaluate(pi, reward="r", tol=1e-12)
    K = dense(nature_kernel(m, v, pi, 0.0, "r", None))
    K_pi = np.einsum("sa,sat->st", pi, K)
    value = np.linalg.solve(np.eye(S) - gamma * K_pi, np.sum(pi * r, axis=1))
    np.testing.assert_allclose(value, v, atol=1e-9)
    np.testing.assert_array_equal(K, dense(m.policy_gradient(pi, reward="r").kernel))
    # Nature's answer to the optimal policy of v is another kernel, worse for pi's designer
    # only by accident: pi's value on it is not pi's robust value.
    other = np.einsum("sa,sat->st", pi, dense(m.worst_case(v)[0]))
    wrong = m.p0 @ np.linalg.solve(np.eye(S) - gamma * other, np.sum(pi * r, axis=1))
    eps = Sampler(m, nature_kernel(m, v, pi, 0.0, "r", None)).episodes(pi, 250, 40_000, seed=3)
    g = discounted_returns(eps.rewards, gamma)
    se = g.std() / np.sqrt(g.size)
    assert abs(g.mean() - m.p0 @ v) < 4 * se
    if abs(wrong - m.p0 @ v) > 20 * se:
        assert abs(g.mean() - wrong) > 10 * se


@pytest.mark.parametrize("ambiguity", NORMS)
def test_robust_policy_gradient_reaches_the_s_rectangular_optimum(ambiguity):
    P, r, kappa, w = model_arrays(4)
    m = build(P, r, np.full(S, 0.6), w, ambiguity, sparse=False, support="simplex")
    best = float(m.p0 @ m.solve(tol=1e-12).v)
    res = rcmdp.train(m, "rpg", iterations=300, seed=0, progress=False)
    got = m.robust_return(res.policy, reward="r", tol=1e-12)
    start = m.robust_return(np.full((S, A), 1.0 / A), reward="r", tol=1e-12)
    assert got <= best + 1e-9
    # The robust return has a kink at a randomised optimum (nature's allocation switches
    # there), where the constant natural step zigzags: 300 steps end 2e-6 to 5e-4 below it.
    assert best - got <= 1e-3 * abs(best) and got > start


@pytest.mark.parametrize("algorithm,extra", [
    ("pg", {}), ("rpg", {"gradient": "mc"}), ("cpg", {}), ("rcpg", {}),
    ("rcpg", {"gradient": "mc", "worst_case": "lagrangian"}), ("rcac", {}),
    ("rcac", {"critic": "td"}), ("epirc", {}), ("lrcpg", {"goal": [0]}),
    ("lrcpg", {"lyapunov": np.arange(S, dtype=float)}),
])  # fmt: skip
def test_every_learner_trains_on_s_rectangular_models(algorithm, extra):
    P, r, kappa, w = model_arrays(6)
    m = rcmdp.RCMDP(P, r, 0.9, kappa, d=-np.random.default_rng(1).random((S, A)),
                    ambiguity="l1w", weights=w, rectangular="s")  # fmt: skip
    uniform = np.full((S, A), 1.0 / A)
    beta = m.robust_return(uniform, reward="d") - 0.05
    m = m.replace(beta=float(beta))
    res = rcmdp.train(m, algorithm, iterations=60, seed=0, progress=False, **extra)
    assert res.policy.shape == (S, A) and np.all(np.isfinite(res.history["robust_r"]))
    again = rcmdp.train(m, algorithm, iterations=60, seed=0, progress=False, **extra)
    np.testing.assert_array_equal(res.policy, again.policy)
    if algorithm in ("rcpg", "epirc") and not extra:
        assert res.satisfied(m)
        assert m.robust_return(res.policy, reward="r") > m.robust_return(uniform, reward="r")


def test_goal_lyapunov_descends_under_its_randomised_policy():
    """V = -(robust value of -1 a step) on the s-rectangular set: V = 0 on the goal, >= 1
    elsewhere, and the fixed point V(s) = 1 + gamma max_P E[V] of its minimising policy."""
    P, r, kappa, w = model_arrays(3)
    m = rcmdp.RCMDP(P, r, 0.9, np.full(S, 0.5), ambiguity="linf", rectangular="s")
    V = rcmdp.lyapunov.goal_lyapunov(m, [0], gamma=0.95)
    assert abs(V[0]) <= 1e-9 and np.all(V[1:] >= 1.0 - 1e-9)
    # -V is the fixed point of the s-rectangular update of the reward -1 (goal absorbing).
    for s in range(1, S):
        c, z = -np.ones(A), np.broadcast_to(0.95 * -V, (A, S)).copy()
        best = update_lp(c, z, P[s], np.ones((A, S), dtype=bool), 0.5, "linf", w[s])
        assert best == pytest.approx(-V[s], abs=1e-7), s
    sa = rcmdp.lyapunov.goal_lyapunov(m.replace(rectangular="sa", budget=0.0), [0], gamma=0.95)
    assert np.all(V >= sa - 1e-9)  # nature delays the goal at least as much as pbar
    with pytest.raises(ValueError, match="^model: descent_check takes s,a-rectangular"):
        rcmdp.lyapunov.descent_check(m, V, np.zeros(S, dtype=int))


# -- the constrained solvers and their certificate ---------------------------------------------

TS, TA = 3, 2  # tiny problems: brute force over the A^S deterministic policies


def tiny(seed, ambiguity, kappa=0.6, tightness=0.6, support="simplex"):
    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.full(TS, 0.6), size=(TS, TA))
    P[0, 0] = [0.0, 0.4, 0.6]  # a zero of pbar
    r = rng.random((TS, TA))
    d = -rng.random((TS, TA))
    w = rng.choice([0.5, 1.0, 2.0], size=(TS, TA, TS))
    m = rcmdp.RCMDP(P, r, 0.9, kappa, d=d, ambiguity=ambiguity, support=support,
                    weights=w if ambiguity == "l1w" else None, rectangular="s")  # fmt: skip
    worst = m.robust_return(m.solve(tol=1e-12).policy, reward="d")
    best = float(m.p0 @ m.solve(reward="d", tol=1e-12).v)
    return m.replace(beta=float(worst + tightness * (best - worst))), (P, r, d, w)


def brute_force_deterministic(m):
    best = -np.inf
    for actions in itertools.product(range(TA), repeat=TS):
        pol = np.array(actions)
        if m.robust_return(pol, reward="d", tol=1e-12) >= m.beta:
            best = max(best, m.robust_return(pol, reward="r", tol=1e-12))
    return best


def slsqp_randomised(m, restarts=12, seed=0):
    """The best feasible robust return SLSQP finds over randomised policies (one probability
    per state, A = 2), from random starts; returns ``(value, policy)``."""
    rng = np.random.default_rng(seed)

    def policy(x):
        x = np.clip(x, 0.0, 1.0)
        return np.column_stack([x, 1.0 - x])

    best = (-np.inf, None)
    for _ in range(restarts):
        res = minimize(
            lambda x: -m.robust_return(policy(x), reward="r", tol=1e-12), rng.random(TS),
            method="SLSQP", bounds=[(0.0, 1.0)] * TS,
            constraints=[{"type": "ineq",
                          "fun": lambda x: m.robust_return(policy(x), reward="d", tol=1e-12)
                          - m.beta}],
            options={"maxiter": 200, "ftol": 1e-12},
        )  # fmt: skip
        pi = policy(res.x)
        if m.robust_return(pi, reward="d", tol=1e-12) >= m.beta - 1e-9:
            value = m.robust_return(pi, reward="r", tol=1e-12)
            if value > best[0]:
                best = (value, pi)
    return best


def assert_lp_fixed_point(m, arrays, ambiguity, pi, reward):
    """The core's robust value of ``pi`` is the fixed point of nature's LP in every state
    (``inner_lp``; unique, the update being a contraction)."""
    P, r, d, w = arrays
    x = r if reward == "r" else d
    v = m.evaluate(pi, reward=reward, tol=1e-12)
    for s in range(TS):
        z = np.broadcast_to(m.gamma * v, (TA, TS))
        got = inner_lp(pi[s], x[s], z, P[s], np.ones((TA, TS), dtype=bool), m.budget, ambiguity,
                       w[s])  # fmt: skip
        assert got == pytest.approx(v[s], abs=1e-9), s


@pytest.mark.filterwarnings("ignore::rcmdp.GapWarning")
@pytest.mark.parametrize("ambiguity", NORMS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_certificate_bounds_every_feasible_policy(ambiguity, seed):
    m, arrays = tiny(seed, ambiguity)
    det = brute_force_deterministic(m)
    rand, pi = slsqp_randomised(m)
    # SLSQP's best, its values checked independently of the core's evaluation.
    if pi is not None:
        assert_lp_fixed_point(m, arrays, ambiguity, pi, "r")
        assert_lp_fixed_point(m, arrays, ambiguity, pi, "d")
    found = max(det, rand)
    for method in ("epigraph", "lagrangian"):  # "auto" is "epigraph" under ambiguity
        try:
            sol = m.solve_constrained(method)
        except rcmdp.InfeasibleError:
            assert method == "lagrangian"
            continue
        assert sol.feasible, method
        assert sol.upper >= sol.value and sol.gap == sol.upper - sol.value
        assert sol.upper >= found - 1e-9, (method, sol.upper, found)
        assert sol.policy.shape == (TS, TA)
        # The reported values are the policy's robust values.
        assert sol.value == pytest.approx(m.robust_return(sol.policy, reward="r"), abs=1e-8)
    # Weak duality at any multiplier: U(mu) bounds every feasible policy found.
    for mu in (0.0, 0.3, 1.0, 3.0, 10.0):
        assert dual_bound(m, np.array([mu])) >= found - 1e-9


@pytest.mark.filterwarnings("ignore::rcmdp.GapWarning")
def test_epigraph_finds_a_randomised_optimum_that_no_deterministic_policy_reaches():
    """On tiny s-rectangular problems the epigraph solver ends at least at the best
    deterministic feasible value, and close to SLSQP's randomised optimum; on some seed the
    randomised optimum lies strictly above every deterministic one."""
    strict = 0
    for seed in range(3):
        m, _ = tiny(seed, "l1", kappa=1.0)
        det = brute_force_deterministic(m)
        rand, _ = slsqp_randomised(m)
        sol = m.solve_constrained("epigraph")
        assert sol.value >= det - 1e-6 * max(1.0, abs(det))
        assert sol.value >= rand - 1e-3 * abs(rand)
        strict += rand > det + 1e-4
    assert strict > 0


def test_budget_zero_lp_is_the_nominal_cmdp():
    m, _ = tiny(3, "l1")
    nominal = m.with_budget(0.0)
    ref = occupancy_lp_value(nominal)
    for method in ("auto", "lp"):
        got = nominal.solve_constrained(method)
        assert got.method == "lp" and got.converged and got.feasible
        assert got.value == pytest.approx(ref, abs=1e-8)
        assert got.upper >= ref - 1e-9 and got.gap <= 1e-7
    with pytest.raises(ValueError, match="^method: 'lp' solves the nominal CMDP"):
        m.solve_constrained("lp")


def test_lagrangian_infeasible_message_names_the_multiplier_search():
    m, _ = tiny(0, "l1")
    best = float(m.p0 @ m.solve(reward="d", tol=1e-12).v)
    impossible = m.replace(beta=best + 1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(rcmdp.InfeasibleError, match="^beta: the robust constrained problem "
                                                        "is infeasible"):  # fmt: skip
            impossible.solve_constrained("lagrangian")
