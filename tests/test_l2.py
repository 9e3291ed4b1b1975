"""The L2 set, ``ambiguity="l2"``: ``||p - pbar||_2 <= psi``, ``p`` in the simplex. References
computed independently: a bisection on the projection path ``proj_simplex(pbar - t z)`` in numpy,
and scipy's SLSQP on the convex program itself."""

import numpy as np
import pytest
import scipy.sparse as sp
from reference import random_row_with_ties
from scipy.optimize import minimize

import rcmdp

GAMMA = 0.9
PSIS = (1e-9, 1e-6, 1e-3, 0.05, 0.3, 0.8, 1.5, 2.0)


def proj_simplex(y):
    u = np.sort(y)[::-1]
    css = np.cumsum(u) - 1.0
    rho = np.nonzero(u - css / np.arange(1, len(y) + 1) > 0)[0][-1]
    return np.maximum(y - css[rho] / (rho + 1), 0.0)


def path_oracle(pbar, z, psi):
    """``(p, value)`` by bisection on ``t`` (the end of the path where ``psi`` reaches it)."""
    if psi == 0:
        return pbar.copy(), pbar @ z
    arg = z == z.min()
    end = np.where(arg, pbar + (1 - pbar[arg].sum()) / arg.sum(), 0.0)
    if np.linalg.norm(end - pbar) <= psi:
        return end, z.min()
    lo, hi = 0.0, 1.0
    while np.linalg.norm(proj_simplex(pbar - hi * z) - pbar) < psi:
        hi *= 2
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if np.linalg.norm(proj_simplex(pbar - mid * z) - pbar) < psi:
            lo = mid
        else:
            hi = mid
    p = proj_simplex(pbar - hi * z)
    return p, p @ z


def slsqp_value(pbar, z, psi):
    n = len(pbar)
    cons = [{"type": "eq", "fun": lambda x: x.sum() - 1.0, "jac": lambda x: np.ones(n)},
            {"type": "ineq", "fun": lambda x: psi**2 - np.sum((x - pbar) ** 2),
             "jac": lambda x: -2 * (x - pbar)}]
    best = np.inf
    for x0 in (pbar.copy(), np.eye(n)[int(np.argmin(z))] * 0.5 + pbar * 0.5):
        res = minimize(lambda x: x @ z, x0, jac=lambda x: z, method="SLSQP",
                       bounds=[(0.0, 1.0)] * n, constraints=cons,
                       options={"ftol": 1e-14, "maxiter": 1000})
        x = res.x
        if abs(x.sum() - 1) < 1e-7 and np.linalg.norm(x - pbar) <= psi + 1e-7 and x.min() > -1e-8:
            best = min(best, x @ z)
    return best



def test_one_row_against_the_path_bisection_and_slsqp():
    rng = np.random.default_rng(0)
    for k in range(200):
        pbar, z = random_row_with_ties(rng)
        for psi in (0.0,) + PSIS:
            p, value = rcmdp.worst_case(pbar, z, psi, ambiguity="l2")
            assert p.min() >= 0 and p.sum() == pytest.approx(1.0, abs=1e-12)
            assert np.linalg.norm(p - pbar) <= psi * (1 + 1e-9) + 1e-15, (k, psi)
            assert value == pytest.approx(p @ z, abs=1e-12)
            _, v_ref = path_oracle(pbar, z, psi)
            assert abs(value - v_ref) <= 1e-9 * (1 + abs(v_ref)), (k, psi, value, v_ref)
            if psi >= 1e-3 and k % 4 == 0:
                v_qp = slsqp_value(pbar, z, psi)
                # SLSQP's iterates meet the ball to about 1e-7 only: agreement to 1e-6.
                assert abs(v_qp - value) <= 1e-6, (k, psi, v_qp, value)


def test_nominal_support_keeps_pbar_support():
    rng = np.random.default_rng(1)
    for _ in range(50):
        pbar, z = random_row_with_ties(rng)
        mask = pbar > 0
        p, value = rcmdp.worst_case(pbar, z, 0.3, ambiguity="l2", support=mask)
        assert np.all(p[~mask] == 0)
        _, v_ref = path_oracle(pbar[mask], z[mask], 0.3)
        assert value == pytest.approx(v_ref, abs=1e-9)


def random_model(rng, n=5, a=3, zeros=0.4):
    P = rng.dirichlet(np.ones(n), size=(n, a))
    P[rng.random(P.shape) < zeros] = 0.0
    for s in range(n):
        for b in range(a):
            if P[s, b].sum() == 0:
                P[s, b, int(rng.integers(n))] = 1.0
    P /= P.sum(axis=2, keepdims=True)
    return P, rng.normal(size=(n, a))


def numpy_operator(P, r, v, psi, nominal, oracle=path_oracle):
    """``max_a r + min_{p in the set} p . (gamma v)`` with a numpy row oracle: the solver's
    fixed point must be this operator's (a contraction: ``|v - v*| <= residual / (1 - gamma)``)."""
    q = np.empty(P.shape[:2])
    for s in range(P.shape[0]):
        for b in range(P.shape[1]):
            m = P[s, b] > 0 if nominal else np.ones(P.shape[0], bool)
            q[s, b] = r[s, b] + oracle(P[s, b][m], GAMMA * v[m], psi)[1]
    return q.max(axis=1)


@pytest.mark.parametrize("layout", ["dense", "dense-nominal", "sparse-nominal"])
def test_robust_vi_against_numpy(layout):
    rng = np.random.default_rng(2)
    nominal = "nominal" in layout
    for psi in (0.0, 0.05, 0.4, 1.5):
        P, r = random_model(rng)
        kernel = sp.csr_array(P.reshape(-1, P.shape[0])) if layout.startswith("sparse") else P
        m = rcmdp.RCMDP(kernel, r, GAMMA, psi, ambiguity="l2",
                        support="nominal" if nominal else "simplex")
        v_star = m.solve(tol=1e-12).v
        residual = np.max(np.abs(numpy_operator(P, r, v_star, psi, nominal) - v_star))
        assert residual / (1 - GAMMA) <= 1e-9
        v = rng.normal(size=P.shape[0])
        K = m.worst_case(v)
        K = K.toarray().reshape(P.shape) if sp.issparse(K) else K
        np.testing.assert_allclose(K.sum(axis=2), 1.0, atol=1e-12)
        assert np.all(np.linalg.norm(K - P, axis=2) <= psi * (1 + 1e-9) + 1e-15)
        np.testing.assert_allclose(m.q(v), r + GAMMA * np.einsum("sat,t->sa", K, v), atol=1e-12)


def test_robust_vi_against_slsqp_on_a_tiny_model():
    rng = np.random.default_rng(3)
    P, r = random_model(rng, n=3, a=2, zeros=0.3)
    m = rcmdp.RCMDP(P, r, GAMMA, 0.3, ambiguity="l2")
    v_star = m.solve(tol=1e-12).v
    oracle = lambda pb, z, psi: (None, slsqp_value(pb, z, psi))  # noqa: E731
    tv = numpy_operator(P, r, v_star, 0.3, False, oracle=oracle)
    assert np.max(np.abs(tv - v_star)) / (1 - GAMMA) <= 1e-5


def softmax(theta):
    e = np.exp(theta - theta.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


@pytest.mark.parametrize("sparse", [False, True])
def test_exact_gradient_against_finite_differences(sparse):
    rng = np.random.default_rng(4)
    P, r = random_model(rng, n=4, a=3, zeros=0.2)
    kernel = sp.csr_array(P.reshape(-1, 4)) if sparse else P
    m = rcmdp.RCMDP(kernel, r, GAMMA, 0.2, ambiguity="l2", support="nominal" if sparse else "simplex")
    theta = rng.normal(size=(4, 3))
    g = m.policy_gradient(softmax(theta), tol=1e-12)
    h = 1e-5
    fd = np.zeros_like(theta)
    for i in np.ndindex(theta.shape):
        e = np.zeros_like(theta)
        e[i] = h
        fd[i] = (m.robust_return(softmax(theta + e), tol=1e-13)
                 - m.robust_return(softmax(theta - e), tol=1e-13)) / (2 * h)
    np.testing.assert_allclose(g.grad, fd, atol=1e-6)


def test_bad_input_and_model_files(tmp_path):
    P = np.full((2, 1, 2), 0.5)
    r = np.zeros((2, 1))
    for bad in (-1.0, np.nan):
        with pytest.raises(ValueError, match="budget"):
            rcmdp.RCMDP(P, r, GAMMA, bad, ambiguity="l2")
        with pytest.raises(ValueError, match="budget"):
            rcmdp.worst_case(np.array([0.5, 0.5]), np.array([0.0, 1.0]), bad, ambiguity="l2")
    # s-rectangular L2 is served (tests/test_srect_smooth.py), with one budget per state.
    with pytest.raises(ValueError, match="budget"):
        rcmdp.RCMDP(P, r, GAMMA, np.full((2, 1), 0.1), ambiguity="l2", rectangular="s")
    with pytest.raises(ValueError, match="support"):
        rcmdp.RCMDP(sp.csr_array(P.reshape(2, 2)), r, GAMMA, 0.1, ambiguity="l2")
    m = rcmdp.RCMDP(P, np.array([[1.0], [0.0]]), GAMMA, 0.2, ambiguity="l2")
    m.save(tmp_path / "m.npz")
    back = rcmdp.RCMDP.load(tmp_path / "m.npz")
    assert back.ambiguity == "l2"
    v = np.array([0.3, -1.0])
    np.testing.assert_array_equal(back.q(v), m.q(v))


def test_long_rows_against_the_path_bisection():
    rng = np.random.default_rng(5)
    for k in range(40):
        n = int(rng.integers(20, 200))
        pbar = rng.dirichlet(np.full(n, 0.3))
        pbar[rng.random(n) < 0.2] = 0.0
        pbar /= pbar.sum()
        z = np.round(rng.normal(size=n), 1)
        for psi in (1e-6, 0.01, 0.1, 0.5):
            p, value = rcmdp.worst_case(pbar, z, psi, ambiguity="l2")
            _, v_ref = path_oracle(pbar, z, psi)
            assert abs(value - v_ref) <= 1e-9 * (1 + abs(v_ref)), (k, psi)
            assert np.linalg.norm(p - pbar) <= psi * (1 + 1e-9) + 1e-15


def test_rounding_level_agreement_on_hard_rows():
    """Ties in ``z``, zeros of ``pbar`` below and above ``min z``, one-point supports, rows of one
    candidate, and budgets from 0 past the simplex's diameter ``sqrt(2)``: the value agrees with
    the path bisection to 1e-12 and the minimiser is in the ball and the simplex."""
    rng = np.random.default_rng(6)
    rows = []
    for k in range(300):
        n = int(rng.integers(1, 40))
        pbar = rng.dirichlet(np.full(n, 0.5))
        kind = k % 4
        if kind == 0:
            pbar = np.eye(n)[int(rng.integers(n))]  # a single support
        elif kind == 1 and n > 1:
            pbar[rng.random(n) < 0.5] = 0.0
            if pbar.sum() == 0:
                pbar[0] = 1.0
            pbar /= pbar.sum()
        z = rng.integers(-2, 3, size=n).astype(float)  # many ties
        if kind == 2:
            z = rng.normal(size=n)
        rows.append((pbar, z))
    rows.append((np.array([1.0]), np.array([3.0])))
    rows.append((np.array([0.5, 0.5, 0.0]), np.array([1.0, 1.0, 1.0])))
    rows.append((np.array([0.0, 1.0, 0.0]), np.array([0.0, 1.0, 0.0])))
    for k, (pbar, z) in enumerate(rows):
        for psi in (0.0, 1e-12, 1e-7, 1e-3, 0.02, 0.1, 0.5, 1.0, np.sqrt(2.0), 3.0):
            p, value = rcmdp.worst_case(pbar, z, psi, ambiguity="l2")
            _, v_ref = path_oracle(pbar, z, psi)
            assert abs(value - v_ref) <= 1e-12 * (1 + abs(v_ref)), (k, psi, value, v_ref)
            assert p.min() >= 0 and abs(p.sum() - 1.0) <= 1e-12
            assert np.linalg.norm(p - pbar) <= psi * (1 + 1e-9) + 1e-15, (k, psi)
            assert abs(value - p @ z) <= 1e-12 * (1 + abs(value))
