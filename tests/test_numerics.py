"""Numerical care: extreme budgets, probabilities at the edges of [0, 1], gamma near 1, huge
rewards, and solves stopped by max_iter.

Documented accuracy (see docs/RELIABILITY.md): the solvers' certificate (``Solution.residual``)
is computed in floating point, so the error a user can rely on is

    ||v - v*||_inf <= tol + FLOOR,   FLOOR = 4 * eps * ||v*||_inf / (1 - gamma)

(eps = 2.2e-16): rounding in ``T v - v`` is amplified by ``gamma / (1 - gamma)`` in the MacQueen
bounds and by the condition number ``~ 1 / (1 - gamma)`` of ``I - gamma K`` in the linear solves.
At gamma = 0.999999 with values ~ 4e5 the floor is ~ 3e-4; with rewards ~ 1e12 at gamma = 0.9 it
is ~ 0.1. Tests that go below the floor use a relative tolerance. Tests marked
``xfail(strict=True)`` record library defects: the *reported* certificate ignores the floor, and
PI does not return when ``tol`` is below it.
"""

import subprocess
import sys
import textwrap
from fractions import Fraction

import numpy as np
import pytest
import scipy.sparse as sp
from conftest import random_model, to_sparse
from reference import (
    lp_robust_pi,
    lp_robust_q,
    lp_worst_case,
    simplex_budget_optimum,
    simplex_budget_policy_value,
)

import rcmdp

EPS = np.finfo(np.float64).eps
BELOW_TWO = [2 - 1e-16, float(np.nextafter(2.0, 0.0)), 2 - 1e-12]  # 2 - 1e-16 == 2.0 in float64
assert BELOW_TWO[0] == 2.0 and BELOW_TWO[1] < 2.0


def floor(v_star, gamma):
    return 4 * EPS * np.abs(v_star).max() / (1 - gamma)


def _check_oracle_point(p, value, pbar, z, psi, mask=None):
    assert np.all(p >= 0.0) and np.all(np.isfinite(p))
    assert abs(p.sum() - pbar.sum()) <= 4 * EPS  # pbar may itself sum to 1 - 1e-16
    assert np.abs(p - pbar).sum() <= psi + 4 * EPS
    if mask is not None:
        assert np.all(p[~mask] == 0.0)
    assert abs(p @ z - value) <= 4 * EPS * max(1.0, np.abs(z).max())


# ---------------------------------------------------------------------------
# Budgets at the edges: 1e-300, the smallest subnormal, and just below 2
# ---------------------------------------------------------------------------

ORACLE_ROWS = [
    np.array([0.3, 0.7, 0.0]),
    np.array([1e-300, 1 - 1e-16, 0.0]),
    np.array([5e-324, 1.0, 0.0]),
    np.array([0.0, 1.0, 0.0]),  # one nonzero
    np.array([1 - 1e-16, 1e-16, 0.0]),
    np.array([0.25, 0.25, 0.5]),
]
ORACLE_Z = [np.array([1.0, 2.0, -1.0]), np.array([-1.0, 2.0, 3.0]), np.array([3.0, 2.0, -1.0])]


@pytest.mark.parametrize("psi", [0.0, 5e-324, 1e-300, 1e-16, 0.3, *BELOW_TWO, 2.0])
@pytest.mark.parametrize("use_mask", [False, True])
def test_oracle_edge_budgets_and_probabilities(psi, use_mask):
    for pbar in ORACLE_ROWS:
        mask = (pbar > 0) if use_mask else None
        allowed = np.ones(3, bool) if mask is None else mask
        for z in ORACLE_Z:
            p, value = rcmdp.worst_case_l1(pbar, z, psi, support=mask)
            _check_oracle_point(p, value, pbar, z, psi, mask)
            scale = np.abs(z).max()
            # never below the best allowed state, never above pbar
            assert z[allowed].min() - 4 * EPS * scale <= value <= pbar @ z + 4 * EPS * scale
            if psi <= 1e-16:
                # a tiny ball: the nominal value up to psi/2 * span(z)
                assert abs(value - pbar @ z) <= psi * scale + 4 * EPS * scale
            if psi >= BELOW_TWO[1]:
                # (almost) the whole simplex: the minimum up to (1 - psi/2) * span(z)
                zmin = z[allowed].min()
                assert abs(value - zmin) <= (1 - psi / 2) * 2 * scale + 4 * EPS * scale
            # the LP agrees up to its own accuracy (it cannot resolve 1e-300)
            ref = lp_worst_case(np.where(pbar < 1e-200, 0.0, pbar), z, psi, mask)[1]
            assert abs(value - ref) <= 1e-9 * scale


def test_oracle_moves_exactly_the_tiny_budget():
    """With psi = 1e-300 the mass moved is psi/2 = 5e-301, received by the argmin state."""
    pbar, z = np.array([0.3, 0.7, 0.0]), np.array([1.0, 2.0, -1.0])
    p, value = rcmdp.worst_case_l1(pbar, z, 1e-300)
    assert p[2] == 5e-301 and p[0] == 0.3 and value == pbar @ z
    # in nominal support the zero state is off limits: nothing can move
    p, value = rcmdp.worst_case_l1(pbar, z, 1e-300, support=pbar > 0)
    assert p[2] == 0.0 and value == pbar @ z


def _model_sa(seed, S=6, A=3, density=0.5):
    return random_model(np.random.default_rng(seed), S, A, density=density, reward="sa")


@pytest.mark.parametrize("sparse", [False, True])
@pytest.mark.parametrize("support", ["simplex", "nominal"])
@pytest.mark.parametrize("tiny", [1e-300, 5e-324])
def test_tiny_budget_equals_nominal(sparse, support, tiny):
    m = _model_sa(400 + sparse)
    P = to_sparse(m["P"]) if sparse else m["P"]
    model = rcmdp.RCMDP(P, m["r"], 0.9, tiny, d=m["d"], support=support)
    nominal = model.with_budget(0.0)
    v = np.random.default_rng(5).normal(scale=3.0, size=6)
    scale = 1.0 + 3.0 * np.abs(v).max()
    assert np.abs(model.q(v, 0.5) - nominal.q(v, 0.5)).max() <= 4 * EPS * scale
    for method in ("vi", "pi"):
        a = model.solve(lam=0.5, tol=1e-10, method=method)
        b = nominal.solve(lam=0.5, tol=1e-10, method=method)
        assert a.converged and np.abs(a.v - b.v).max() <= 1e-12
    pol = np.arange(6) % 3
    assert np.abs(model.evaluate(pol) - nominal.evaluate(pol)).max() <= 1e-12


@pytest.mark.parametrize("sparse", [False, True])
@pytest.mark.parametrize("psi", BELOW_TWO)
def test_budget_just_below_two_is_the_closed_form(sparse, psi):
    """Simplex support, (S, A) rewards: at psi -> 2 nature sends every row to argmin v; with
    psi = 2 - delta it keeps at most delta/2 of the mass elsewhere, which moves a value by at
    most (delta/2) * span / (1 - gamma)."""
    m = _model_sa(410 + sparse, S=8, A=3, density=0.4)
    gamma = 0.9
    P = to_sparse(m["P"]) if sparse else m["P"]
    model = rcmdp.RCMDP(P, m["r"], gamma, psi)
    span = 2 * np.abs(m["r"]).max() / (1 - gamma)
    slack = (1 - psi / 2) * span / (1 - gamma) + 1e-13
    rng = np.random.default_rng(6)
    for pol in (rng.integers(0, 3, size=8), rng.dirichlet(np.ones(3), size=8)):
        ref = simplex_budget_policy_value(m["r"], gamma, pol)
        assert np.abs(model.evaluate(pol, tol=1e-11) - ref).max() <= 1e-11 + slack
    for method in ("vi", "pi"):
        sol = model.solve(tol=1e-10, method=method)
        ref = simplex_budget_optimum(m["r"], gamma)
        assert np.abs(sol.v - ref).max() <= 1e-10 + slack


# ---------------------------------------------------------------------------
# Probabilities at the edges inside a model
# ---------------------------------------------------------------------------


def _edge_kernel():
    """S=3, A=2 rows with entries 1e-300, the smallest subnormal, 1 - 1e-16 and one-hot rows."""
    P = np.zeros((3, 2, 3))
    P[0, 0] = [1e-300, 1 - 1e-16, 1e-16]
    P[0, 1] = [0.0, 0.0, 1.0]  # one nonzero
    P[1, 0] = [5e-324, 1.0, 0.0]
    P[1, 1] = [0.5, 0.0, 0.5]
    P[2, 0] = [1.0, 0.0, 0.0]  # one nonzero
    P[2, 1] = [1 - 1e-16, 0.0, 1e-16]
    return P


EDGE_R = np.array([[0.2, -0.5], [1.0, 0.3], [-0.7, 0.4]])


@pytest.mark.parametrize("sparse", [False, True])
@pytest.mark.parametrize("support", ["simplex", "nominal"])
@pytest.mark.parametrize("psi", [0.0, 1e-300, 0.3, 1.0, BELOW_TWO[1], 2.0])
def test_edge_probabilities_model_equals_lp(sparse, support, psi):
    P = _edge_kernel()
    model = rcmdp.RCMDP(to_sparse(P) if sparse else P, EDGE_R, 0.9, psi, support=support)
    mask = None if support == "simplex" else P > 0
    P_lp = np.where(P < 1e-200, 0.0, P)  # HiGHS cannot resolve 1e-300; the values differ by less
    rng = np.random.default_rng(7)
    for _ in range(3):
        v = rng.normal(scale=2.0, size=3)
        q = model.q(v)
        assert np.all(np.isfinite(q))
        ref = lp_robust_q(P_lp, EDGE_R, 0.9, psi, v, mask)
        assert np.abs(q - ref).max() <= 1e-9 * (1 + np.abs(v).max())
        K = model.worst_case(v)
        K = K.toarray().reshape(3, 2, 3) if sparse else K
        assert np.all(K >= 0) and np.abs(K.sum(axis=2) - P.sum(axis=2)).max() <= 4 * EPS
        assert np.all(np.abs(K - P).sum(axis=2) <= psi + 4 * EPS)
        if mask is not None:
            assert np.all(K[~mask] == 0.0)
    v_ref, _, bellman_residual = lp_robust_pi(P_lp, EDGE_R, 0.9, psi, mask)
    for method in ("vi", "pi"):
        sol = model.solve(tol=1e-10, method=method)
        assert sol.converged
        assert np.abs(sol.v - v_ref).max() <= 1e-10 + bellman_residual / (1 - 0.9) + 1e-9


@pytest.mark.parametrize("sparse", [False, True])
def test_tiny_entries_are_nominal_support(sparse):
    """Nominal support is the nonzero pattern: an entry of 1e-300 (or a subnormal) lets nature
    move up to psi/2 onto that state, so the value differs from the model where it is 0."""
    P = _edge_kernel()
    P_zeroed = np.where(P < 1e-200, 0.0, P)
    v = np.array([-10.0, 1.0, 1.0])  # state 0 is the bad one
    build = (lambda X: to_sparse(X)) if sparse else (lambda X: X)
    with_tiny = rcmdp.RCMDP(build(P), EDGE_R, 0.9, 0.4, support="nominal")
    zeroed = rcmdp.RCMDP(build(P_zeroed), EDGE_R, 0.9, 0.4, support="nominal")
    q, q0 = with_tiny.q(v), zeroed.q(v)
    # rows (0, 0) and (1, 0) hold a tiny entry on state 0: 0.2 mass moves there
    for s, a in ((0, 0), (1, 0)):
        assert abs((q0[s, a] - q[s, a]) - 0.9 * 0.2 * 11.0) <= 1e-12
    other = np.ones((3, 2), bool)
    other[0, 0] = other[1, 0] = False
    assert np.array_equal(q[other], q0[other])
    if sparse:
        # an explicitly stored zero is support too (CRAAM convention), like the tiny entry
        M = sp.coo_array(P_zeroed.reshape(6, 3))
        rows, cols = np.r_[M.row, 0, 2], np.r_[M.col, 0, 0]  # rows (0, 0) and (1, 0), state 0
        explicit = sp.csr_array((np.r_[M.data, 0.0, 0.0], (rows, cols)), shape=(6, 3))
        assert explicit.nnz == M.nnz + 2
        model = rcmdp.RCMDP(explicit, EDGE_R, 0.9, 0.4, support="nominal")
        assert np.abs(model.q(v) - q).max() <= 1e-15


# ---------------------------------------------------------------------------
# gamma = 0.999999 on a 2-state model solved exactly
# ---------------------------------------------------------------------------

GAMMA_HI = 0.999999


def _two_state(gamma, scale=1.0):
    """Two states, two actions; action 1 is dominated (reward 1 lower, same transitions).
    pbar rows (3/4, 1/4) and (1/4, 3/4), budget 1/8: nature moves 1/16 from state 0 (the better
    one) to state 1 in both rows, K = [[11/16, 5/16], [3/16, 13/16]]: all dyadic, so K is exact
    in float64 and v* = (I - gamma K)^{-1} r can be solved exactly in rationals."""
    P = np.zeros((2, 2, 2))
    P[0, :] = [0.75, 0.25]
    P[1, :] = [0.25, 0.75]
    r = np.array([[1.0, 0.0], [0.0, -1.0]]) * scale
    model = rcmdp.RCMDP(P, r, gamma, 0.125)
    return model, _two_state_exact(gamma, scale)


def _two_state_exact(gamma, scale=1.0):
    g, c = Fraction(gamma), Fraction(scale)
    a, b = Fraction(11, 16), Fraction(3, 16)
    m11, m12, m21, m22 = 1 - g * a, -g * (1 - a), -g * b, 1 - g * (1 - b)
    det = m11 * m22 - m12 * m21
    v0, v1 = c * m22 / det, -c * m21 / det
    # by hand: stationary law of K is (3/8, 5/8) and v0 - v1 = 1 / (1 - gamma / 2), so
    # v0 = 3/(8(1-g)) + 5/(8(1-g/2)),  v1 = 3/(8(1-g)) - 3/(8(1-g/2))
    hand0 = c * (Fraction(3, 8) / (1 - g) + Fraction(5, 8) / (1 - g / 2))
    hand1 = c * (Fraction(3, 8) / (1 - g) - Fraction(3, 8) / (1 - g / 2))
    assert (v0, v1) == (hand0, hand1)
    return np.array([float(v0), float(v1)])


@pytest.mark.parametrize("method", ["vi", "pi"])
@pytest.mark.parametrize("tol", [1e-8, 1e-4])
def test_gamma_near_one_exact_reference(method, tol):
    model, v_star = _two_state(GAMMA_HI)
    assert 3.7e5 < v_star.min()  # the values are large: 1 / (1 - gamma) = 1e6
    sol = model.solve(tol=tol, method=method)
    err = np.abs(sol.v - v_star).max()
    # Below the rounding floor nothing can be certified: the solver says so instead of
    # claiming tol, and its reported bound is honest either way.
    assert sol.converged == (sol.residual <= tol)
    assert err <= sol.residual
    assert np.array_equal(sol.policy, [0, 0])
    assert err <= tol + floor(v_star, GAMMA_HI)
    # the worst case is the one derived by hand
    K = model.worst_case(sol.v)
    assert np.array_equal(K[:, 0], [[0.6875, 0.3125], [0.1875, 0.8125]])
    # value iteration reaches far below the floor on this model
    if method == "vi":
        assert np.abs(sol.v - v_star).max() <= tol + 1e-8


def test_gamma_near_one_evaluate_and_linear_solve():
    model, v_star = _two_state(GAMMA_HI)
    with pytest.warns(RuntimeWarning, match="below float64 resolution"):
        v = model.evaluate(np.array([0, 0]))
    assert np.abs(v - v_star).max() <= 1e-10 + floor(v_star, GAMMA_HI)
    # numpy's float64 linear solve of the same system is no better than the floor either
    K = np.array([[0.6875, 0.3125], [0.1875, 0.8125]])
    lin = np.linalg.solve(np.eye(2) - GAMMA_HI * K, [1.0, 0.0])
    assert np.abs(lin - v_star).max() <= floor(v_star, GAMMA_HI)
    assert model.robust_return(np.array([0, 1])) < model.robust_return(np.array([0, 0]))


@pytest.mark.parametrize("method,tol", [("pi", 1e-8), ("vi", 1e-10)])
def test_certificate_is_sound_near_gamma_one(method, tol):
    model, v_star = _two_state(GAMMA_HI)
    sol = model.solve(tol=tol, method=method)
    err = np.abs(sol.v - v_star).max()
    assert err <= sol.residual or not sol.converged, (err, sol.residual, sol.converged)


# ---------------------------------------------------------------------------
# Rewards of 1e12
# ---------------------------------------------------------------------------

BIG = 1e12


@pytest.mark.parametrize("sparse", [False, True])
@pytest.mark.parametrize("support", ["simplex", "nominal"])
def test_huge_rewards_relative_accuracy(sparse, support):
    m = random_model(np.random.default_rng(420 + sparse), 7, 3, density=0.5, reward="sa")
    P = to_sparse(m["P"]) if sparse else m["P"]
    gamma = 0.9
    small = rcmdp.RCMDP(P, m["r"], gamma, m["budget"], d=m["d"], support=support)
    big = rcmdp.RCMDP(P, m["r"] * BIG, gamma, m["budget"], d=m["d"] * BIG, support=support)
    v = np.random.default_rng(8).normal(size=7)
    # one sweep: relative accuracy to a few ulps
    q_small, q_big = small.q(v, 0.5), big.q(v * BIG, 0.5)
    assert np.all(np.isfinite(q_big))
    assert np.abs(q_big / BIG - q_small).max() <= 1e-14 * (1 + np.abs(q_small).max())
    # solves with a relative tolerance (tol = 1e-9 * value scale, far above the floor)
    scale = BIG * np.abs(m["r"] + 0.5 * m["d"]).max() / (1 - gamma)
    ref = small.solve(lam=0.5, tol=1e-12)
    for method in ("vi", "pi"):
        sol = big.solve(lam=0.5, tol=1e-9 * scale, method=method)
        assert sol.converged and sol.residual <= 1e-9 * scale
        assert np.abs(sol.v - BIG * ref.v).max() <= 2e-9 * scale
    pol = np.arange(7) % 3
    e_big = big.evaluate(pol, reward="d", tol=1e-9 * scale)
    assert np.abs(e_big - BIG * small.evaluate(pol, reward="d")).max() <= 2e-9 * scale


def test_power_of_two_rewards_scale_exactly():
    """Scaling rewards, v and tol by 2**40 (about 1.1e12) is exact in binary floating point:
    every operation of a sweep and of the solvers commutes with it, so results are bit-equal."""
    m = random_model(np.random.default_rng(430), 6, 2, density=0.6, reward="sas")
    c = 2.0**40
    small = rcmdp.RCMDP(m["P"], m["r"], 0.9, m["budget"], d=m["d"])
    big = rcmdp.RCMDP(m["P"], m["r"] * c, 0.9, m["budget"], d=m["d"] * c)
    v = np.random.default_rng(9).normal(size=6)
    assert np.array_equal(big.q(v * c, 0.25), small.q(v, 0.25) * c)
    assert np.array_equal(big.worst_case(v * c, 0.25), small.worst_case(v, 0.25))
    for method in ("vi", "pi"):
        a, b = (
            small.solve(lam=0.25, tol=1e-9, method=method),
            big.solve(lam=0.25, tol=1e-9 * c, method=method),
        )
        assert np.array_equal(b.v, a.v * c) and a.iterations == b.iterations


@pytest.mark.parametrize("method", ["vi", "pi"])
def test_certificate_is_sound_for_huge_rewards(method):
    model, v_star = _two_state(0.9, scale=BIG)
    sol = model.solve(method=method, max_iter=50)
    err = np.abs(sol.v - v_star).max()
    assert err <= sol.residual or not sol.converged, (err, sol.residual, sol.converged)


HUGE_PI = textwrap.dedent(
    """
    import numpy as np, rcmdp
    rng = np.random.default_rng(1)
    P = rng.dirichlet(np.ones(6), size=(6, 2))
    r = rng.uniform(-1, 1, (6, 2)) * 1e12
    sol = rcmdp.RCMDP(P, r, 0.9, 0.3).solve(method="pi")  # default tol=1e-8, max_iter=None
    print(sol.converged, sol.residual)
    """
)


def test_pi_returns_when_tol_is_below_resolution():
    try:
        out = subprocess.run(
            [sys.executable, "-c", HUGE_PI], capture_output=True, text=True, timeout=8
        )
    except subprocess.TimeoutExpired:
        pytest.fail("solve(method='pi') did not return within 8 s")
    assert out.returncode == 0, out.stderr


# ---------------------------------------------------------------------------
# max_iter: stop, say so, and leave a valid bound
# ---------------------------------------------------------------------------


def _chain(n=12):
    """A deterministic chain: 'stay' earns 0.1, 'right' earns 0 and moves on, the end pays 1.
    Value information travels one state per improvement, so PI needs about n improvements."""
    P = np.zeros((n, 2, n))
    r = np.zeros((n, 2))
    for s in range(n):
        P[s, 0, s] = 1.0
        P[s, 1, min(s + 1, n - 1)] = 1.0
        r[s, 0] = 0.1
    r[n - 1] = 1.0
    return P, r


@pytest.mark.parametrize("sparse", [False, True])
@pytest.mark.parametrize("support", ["simplex", "nominal"])
@pytest.mark.parametrize("method", ["vi", "pi"])
def test_max_iter_three_stops_unconverged(sparse, support, method):
    P, r = _chain()
    model = rcmdp.RCMDP(to_sparse(P) if sparse else P, r, 0.95, 0.05, support=support)
    tol = 1e-8
    sol = model.solve(tol=tol, method=method, max_iter=3)
    assert sol.converged is False
    assert sol.residual > tol
    assert 1 <= sol.iterations <= 3
    assert np.all(np.isfinite(sol.v)) and sol.q.shape == (12, 2)
    # the residual is still a valid bound on the distance to the optimum
    full = model.solve(tol=1e-12, method=method)
    assert full.converged and full.iterations > 3
    assert np.abs(sol.v - full.v).max() <= sol.residual + 1e-12
    # evaluate with too small a max_iter raises instead of returning an uncertified value
    with pytest.raises(RuntimeError, match="max_iter"):
        model.evaluate(np.zeros(12, dtype=np.int64), tol=1e-12, max_iter=1)
